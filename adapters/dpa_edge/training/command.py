"""``dpa-motion train`` (and ``python -m dpa_edge.train``): the command line of a training run."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import fields, replace
from typing import Any

import torch

from dpa_edge.model.recipe import DATASETS, MIXED_PRECISION, OPTIMIZERS, PRESETS, TrainConfig, preset
from dpa_edge.training.train import NonFiniteLossError, train

_FIELD_HELP = {
    "num_layers": "decoder layers",
    "latent_dim": "the decoder's width",
    "num_heads": "attention heads",
    "ff_size": "feed-forward width",
    "dropout": "dropout probability",
    "dataset": "embedded (the shipped clips) or aist_amass (your --aist-dir / --amass-dir; implied by them)",
    "window": "frames per training window (30 fps)",
    "stride": "frames between window starts",
    "num_classes": "the number of classes the data must have, or 'auto': as many as the data has",
    "mirror": "add every training window's left/right mirror image",
    "heading_copies": "copies of every window turned by a random heading",
    "batch_size": "windows per optimizer step, over all processes",
    "class_balance": "class-balanced batches drawn with replacement; --no-class-balance: epoch permutations",
    "root_velocity": "the horizontal root as per-frame velocity; --no-root-velocity: EDGE's absolute positions",
    "precondition": "EDM preconditioning of the x0 network",
    "learning_rate": "the optimizer's learning rate",
    "weight_decay": "the optimizer's weight decay",
    "optimizer": "the optimizer",
    "adan_betas": "Adan's three betas",
    "max_grad_norm": "gradient clipping norm (0: no clipping)",
    "ema_decay": "EMA decay of the weights",
    "ema_warmup": "EMA warm-up: decay min(ema_decay, (1 + s) / (10 + s)) at step s",
    "cond_drop_prob": "probability that an item trains the unconditional (null) output",
    "num_train_timesteps": "diffusion steps of the cosine schedule",
    "epochs": "passes over the training windows (clears the preset's max_steps unless --max-steps is given too)",
    "max_steps": "optimizer steps of the run ('none': run --epochs); wins over epochs",
    "checkpoint_every": "steps between checkpoints",
    "log_every": "steps averaged into one entry of the loss log",
    "mixed_precision": "no; bf16 (autocast, CPU or GPU); fp16 (GPU, loss scaling); auto: bf16 or fp16 on a GPU, "
                       "no on a CPU",
    "seed": "seeds the weights, the augmentation, the split, the data order and every step",
}
"""The help of each `TrainConfig` field's command-line option (``--num-layers`` for ``num_layers``)."""
_ALIASES = {"learning_rate": ("--lr",), "max_steps": ("--steps",)}
_CHOICES = {"dataset": DATASETS, "optimizer": OPTIMIZERS, "mixed_precision": MIXED_PRECISION}


def _optional_int(text: str) -> int | None:
    """An integer, or ``none`` / ``auto`` for None (take it from elsewhere: the data, the other run length)."""
    if text.lower() in ("none", "auto"):
        return None
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer or 'auto' / 'none', got {text!r}") from None


def _shown(value: Any, name: str) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if value is None:
        return "auto" if name == "num_classes" else "none"
    if isinstance(value, tuple):
        return " ".join(f"{v:g}" for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def _preset_values(name: str) -> str:
    return "presets: " + ", ".join(f"{label} {_shown(getattr(config, name), name)}"
                                   for label, config in sorted(PRESETS.items()))


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """One option per `TrainConfig` field (``--num-layers``, ...); an option not given is absent from the namespace.

    The help of each shows every preset's value, so it is true whichever preset a run starts from.
    """
    group = parser.add_argument_group("settings (each overrides the --config preset's value, shown in brackets)")
    for spec in fields(TrainConfig):
        name = spec.name
        flags = (f"--{name.replace('_', '-')}", *_ALIASES.get(name, ()))
        common = {"dest": name, "default": argparse.SUPPRESS, "help": f"{_FIELD_HELP[name]} [{_preset_values(name)}]"}
        kind = str(spec.type)
        if kind == "bool":
            group.add_argument(*flags, action=argparse.BooleanOptionalAction, **common)
        elif name in _CHOICES:
            group.add_argument(*flags, choices=_CHOICES[name], **common)
        elif kind.startswith("tuple"):
            group.add_argument(*flags, type=float, nargs=3, metavar=("B1", "B2", "B3"), **common)
        elif kind == "int | None":
            group.add_argument(*flags, type=_optional_int, metavar="N", **common)
        else:
            group.add_argument(*flags, type={"int": int, "float": float}[kind], **common)


def add_train_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the training options to `parser`: the run's, the data's and one per `TrainConfig` field."""
    presets = "default (1.8 M parameters, the embedded clips, CPU-sized) or paper (EDGE's sizes, your AIST++ / AMASS)"
    parser.add_argument("--config", default="default", help=f"a preset: {presets} (default: %(default)s)")
    parser.add_argument("--config-file", help="a TrainConfig JSON file instead of a preset")
    parser.add_argument("--out", required=True, help="output directory (checkpoint, model, log, loss curve, "
                                                     "data summary)")  # fmt: skip
    parser.add_argument("--max-minutes", type=float, help="stop after this many minutes, saving everything")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    parser.add_argument("--init-from", metavar="MODEL_DIR",
                        help="fine-tune an exported model folder (same architecture; fresh optimizer and step count)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar (the data summary is still printed)")
    parser.add_argument("--threads", type=int, help="torch CPU threads (torch.set_num_threads)")
    data = parser.add_argument_group("your own data (dataset aist_amass)")
    data.add_argument("--aist-dir", metavar="DIR", help="AIST++'s motions/ folder (*.pkl named by genre: gBR_..., "
                                                        "each genre a class)")  # fmt: skip
    data.add_argument("--amass-dir", metavar="DIR", help="an AMASS folder, searched recursively for *_poses.npz / "
                                                         "*_stageii.npz (the class everyday); shape files are "
                                                         "skipped")  # fmt: skip
    data.add_argument("--humanml3d-index", metavar="CSV", help="HumanML3D's index.csv: train on its AMASS "
                                                               "subsequences (of --amass-dir) instead of whole files")
    data.add_argument("--classes", type=lambda text: tuple(c.strip() for c in text.split(",") if c.strip()),
                      metavar="A,B,...", help="train on these classes of the data only (default: all it has)")
    add_config_arguments(parser)
    return parser


def build_parser() -> argparse.ArgumentParser:
    """The ``dpa-motion train`` argument parser (also ``python -m dpa_edge.train`` and ``accelerate launch``)."""
    description = ("Train a class-conditioned EDGE DanceDecoder with EDGE's recipe on the embedded clips or on your "
                   "own AIST++ / AMASS / HumanML3D data.")
    parser = argparse.ArgumentParser(prog="dpa-motion train", description=description,
                                     epilog="Several GPUs: accelerate launch --num_processes N -m dpa_edge.train "
                                            "OPTIONS; several CPU processes: torchrun --nproc_per_node N -m "
                                            "dpa_edge.train OPTIONS (the same options).")  # fmt: skip
    return add_train_arguments(parser)


def config_from_args(args: argparse.Namespace, report: Callable[[str], None] | None = None) -> TrainConfig:
    """The preset or config file of `args` with its command-line settings applied.

    ``--epochs`` alone clears the preset's ``max_steps`` (so the epochs count); data folders given with the
    embedded data set of a preset switch it to ``aist_amass`` (a note goes to `report`); an explicit
    ``--dataset embedded`` with data folders is refused.
    """
    config = TrainConfig.from_json(args.config_file) if args.config_file else preset(args.config)
    changes = {f.name: getattr(args, f.name) for f in fields(TrainConfig) if hasattr(args, f.name)}
    if changes.get("epochs") is not None and "max_steps" not in changes:
        changes["max_steps"] = None
    folders = [f"--{n.replace('_', '-')}" for n in ("aist_dir", "amass_dir", "humanml3d_index")
               if getattr(args, n, None) is not None]  # fmt: skip
    if folders and changes.get("dataset", config.dataset) == "embedded":
        if changes.get("dataset") == "embedded":
            raise ValueError(f"--dataset embedded reads no folders, but {' and '.join(folders)} were given: drop "
                             "--dataset (or say --dataset aist_amass) to train on your data")  # fmt: skip
        changes["dataset"] = "aist_amass"
        if report is not None:
            report(f"note: {' and '.join(folders)} given: dataset aist_amass (the preset's window {config.window} "
                   f"and stride {config.stride} kept; --config paper has the paper's 150 and 15)")  # fmt: skip
    return replace(config, **changes)


def run_from_args(args: argparse.Namespace, command: str | None = None) -> int:
    """Train as the parsed `args` say; print the outcome; return the exit status (2: bad input, 1: diverged)."""
    prog = "dpa-motion train"
    try:
        config = config_from_args(args, report=print)
        if args.threads is not None:
            torch.set_num_threads(args.threads)
        result = train(config, args.out, resume=args.resume, init_from=args.init_from,
                       max_minutes=args.max_minutes, quiet=args.quiet, aist_dir=args.aist_dir,
                       amass_dir=args.amass_dir, humanml3d_index=args.humanml3d_index, classes=args.classes,
                       command=command)  # fmt: skip
    except NonFiniteLossError as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 1
    except (ValueError, OSError) as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 2
    if int(os.environ.get("RANK", "0")) != 0:  # one outcome for a run of several processes
        return 0
    losses = ", ".join(f"{k} {v:.4f}" for k, v in result.final_losses.items())
    print(f"{result.stop_reason} at step {result.step} after {result.elapsed_s / 60:.1f} min; {losses}")
    print(f"model: {result.model_dir}; log: {result.log_path}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``dpa-motion train`` (and of ``python -m dpa_edge.train`` / ``accelerate launch -m``)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    return run_from_args(args, command="dpa-motion train " + " ".join(argv))


if __name__ == "__main__":
    sys.exit(main())
