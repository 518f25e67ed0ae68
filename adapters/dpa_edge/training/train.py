"""Training a class-conditioned `DanceDecoder` with EDGE's recipe (Tseng et al. 2023, ``EDGE.train_loop``).

x0 prediction under the cosine schedule over 1000 steps (diffusers' ``squaredcos_cap_v2``, EDGE's
``cosine_beta_schedule``), EDGE's four-term objective (`dpa_edge.training.losses`), condition dropout 0.25 through a
random keep mask (EDGE's learned null), Adan (``adan-pytorch``; torch's AdamW as the tested fallback), an
EMA of the weights, gradient clipping, on `accelerate`: one CPU, one GPU, or several processes, each a share of
the global batch: ``accelerate launch --num_processes N -m dpa_edge.train ...`` on N GPUs, ``torchrun
--nproc_per_node N -m dpa_edge.train ...`` on a CPU-only machine (gloo).
Mixed precision (``--mixed-precision``): bf16 autocast on a CPU or a GPU, fp16 (with accelerate's loss scaling) on
a GPU; the weights, the EMA and the optimizer state stay float32.

Data: the embedded set, or your own AIST++ / AMASS / HumanML3D copies (`dpa_edge.data.sources`). Before the first
step the run prints a table of sequences and windows per class and split, refuses a class without a training
window and warns of classes without held-out windows and of sequences shorter than a window; the table is saved
as ``data_summary.txt`` / ``.json``. A non-finite loss stops the run (`NonFiniteLossError`, naming the step and the
batch's clips) before the optimizer step, so the last checkpoint stays good.

Determinism: the data order of epoch ``e`` is a permutation drawn from a generator seeded by
``(seed, e)``; the timesteps, noise, keep mask and dropout of step ``s`` come from generators seeded by
``(seed, s, process)``. The randomness of a step is therefore a function of its index, so a resumed run
(model, EMA and optimizer state restored from the checkpoint) repeats an uninterrupted one exactly on the CPU.

Layout of an output directory: ``training_state.pt`` (the resumable checkpoint, written atomically: step, config,
classes, normaliser, loss history, the model's and the EMA's weights and the optimizer state, all float32: with
Adan's four tensors per parameter (m, v, n, the previous gradient) 24 bytes per parameter, 1.13 GB for the paper
model's 47.0 M parameters: model 188 MB, EMA 188 MB, Adan 752 MB), ``model/`` (the EMA weights as safetensors +
config.json, the normaliser, ``classes.json``, ``training.json`` with the data's `DataSpec` under ``"data"``;
188 MB for the paper model), ``data_summary.txt`` / ``.json``, ``train_log.json`` and ``loss_curve.png``.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import contextmanager, nullcontext
from copy import deepcopy
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
from diffusers import DDPMScheduler
from tqdm.auto import tqdm

from dpa_edge.checks import check_choice
from dpa_edge.data import WindowSet
from dpa_edge.data.sources import (
    DataSpec,
    DataSummary,
    check_trainable,
    summarize_windows,
)
from dpa_edge.model.checkpoint import load_model_with_normalizer
from dpa_edge.model.folder import CLASSES_FILE
from dpa_edge.model.network import DanceDecoder
from dpa_edge.model.recipe import (  # re-exported: the recipe is training's configuration
    DATASETS,
    MIXED_PRECISION,
    OPTIMIZERS,
    PRESETS,
    TrainConfig,
    preset,
    steps_per_epoch,
)
from dpa_edge.model.representation import MinMaxNormalizer
from dpa_edge.training.checkpoints import (
    _CHECKPOINT_FORMAT,
    _normalizer_from_state,
    _normalizer_state,
    check_resumable,
    export_model,
    load_checkpoint,
    save_checkpoint,
)
from dpa_edge.training.data import (
    _STREAM_DROPOUT,
    _STREAM_STEP,
    TrainData,
    _stream_seed,
    batch_indices,
    data_spec,
    load_training_data,
    prepare_data,
)
from dpa_edge.training.losses import EdgeLosses, edge_loss

__all__ = [
    "CHECKPOINT_FILE",
    "DATASETS",
    "MODEL_SUBDIR",
    "NonFiniteLossError",
    "OPTIMIZERS",
    "PRESETS",
    "TrainConfig",
    "TrainData",
    "TrainResult",
    "data_spec",
    "ema_decay_at",
    "load_checkpoint",
    "load_training_data",
    "prepare_data",
    "preset",
    "save_checkpoint",
    "train",
    "training_step",
]

CHECKPOINT_FILE = "training_state.pt"
MODEL_SUBDIR = "model"
LOG_FILE = "train_log.json"
CURVE_FILE = "loss_curve.png"
SUMMARY_FILE = "data_summary"  # .txt and .json
LOSS_TERMS = ("total", "simple", "velocity", "fk", "foot")


# ------------------------------------------------------------------------------------------------ steps


def noise_scheduler(config: TrainConfig) -> DDPMScheduler:
    """The forward process: cosine betas over `num_train_timesteps` (EDGE's schedule), x0 prediction."""
    return DDPMScheduler(num_train_timesteps=config.num_train_timesteps, beta_schedule="squaredcos_cap_v2",
                         prediction_type="sample")


def training_step(model: torch.nn.Module, x0: torch.Tensor, labels: torch.Tensor, scheduler: DDPMScheduler,
                  config: TrainConfig, generator: torch.Generator,
                  autocast: Callable[[], Any] | None = None) -> EdgeLosses:
    """EDGE's loss of one batch: noise `x0` (B, L, F) at random timesteps, predict x0, compare.

    Items whose random keep mask is False (probability `cond_drop_prob`) train the learned null.
    The draws come from `generator` (on the CPU) in a fixed order: timesteps, noise, keep mask.
    """
    batch = x0.shape[0]
    t = torch.randint(0, config.num_train_timesteps, (batch,), generator=generator)
    noise = torch.randn(x0.shape, generator=generator, dtype=x0.dtype)
    keep = torch.rand(batch, generator=generator) >= config.cond_drop_prob
    t, noise, keep = t.to(x0.device), noise.to(x0.device), keep.to(x0.device)
    x_t = scheduler.add_noise(x0, noise, t)
    with autocast() if autocast is not None else nullcontext():
        prediction = model(x_t, t, labels, keep_mask=keep)
    return edge_loss(prediction.float(), x0)


def ema_decay_at(config: TrainConfig, step: int) -> float:
    """The EMA decay applied after optimizer step `step` (0-based), with the optional warm-up."""
    if not config.ema_warmup:
        return config.ema_decay
    return min(config.ema_decay, (1 + step) / (10 + step))


@torch.no_grad()
def update_ema(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    """``ema = decay * ema + (1 - decay) * model`` for parameters; buffers are copied."""
    for averaged, current in zip(ema.parameters(), model.parameters()):
        averaged.lerp_(current.detach().to(averaged.dtype), 1.0 - decay)
    for averaged, current in zip(ema.buffers(), model.buffers()):
        averaged.copy_(current)


def make_optimizer(model: torch.nn.Module, config: TrainConfig) -> torch.optim.Optimizer:
    """Adan with EDGE's betas, or torch's AdamW."""
    if config.optimizer == "adan":
        from adan_pytorch import Adan

        return Adan(model.parameters(), lr=config.learning_rate, betas=config.adan_betas,
                    weight_decay=config.weight_decay)
    return torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)


# ------------------------------------------------------------------------------------------------ the loop


@dataclass(frozen=True)
class TrainResult:
    """What `train` did: the last step, why it stopped, its wall time, the final losses and its files."""

    step: int
    stop_reason: str
    elapsed_s: float
    final_losses: dict[str, float]
    model_dir: Path
    log_path: Path


@dataclass
class _Run:
    """The live objects of a run (private to `train`)."""

    accelerator: Any
    model: torch.nn.Module
    ema: DanceDecoder
    optimizer: torch.optim.Optimizer
    scheduler: DDPMScheduler
    data: TrainData
    config: TrainConfig
    out: Path
    step: int = 0
    elapsed_s: float = 0.0
    history: list[dict[str, float]] = field(default_factory=list)
    saved_step: int | None = None
    data_record: dict[str, Any] | None = None


def _resolve_mixed_precision(setting: str) -> str:
    """`mixed_precision` for accelerate: ``"auto"`` is off on a CPU and bf16 (else fp16) on a GPU.

    bf16 runs on a CPU too (torch's CPU autocast); fp16 needs a GPU.
    """
    check_choice("mixed_precision", setting, list(MIXED_PRECISION))
    if not torch.cuda.is_available():
        if setting == "fp16":
            raise ValueError("`mixed_precision` 'fp16' needs a GPU (fp16 autocast and loss scaling are CUDA's); "
                             "on a CPU use 'bf16' or 'no'")  # fmt: skip
        return "no" if setting == "auto" else setting
    if setting == "auto":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp16"
    return setting


def _accelerator(mixed_precision: str) -> Any:
    """An `accelerate.Accelerator` with this mixed precision.

    accelerate keeps one process-wide state and refuses a second Accelerator with another precision; in a single
    process (not under ``accelerate launch``) that state is reset first, so runs with different settings can
    follow each other in one Python session. On a machine without CUDA the processes are CPU processes, so that
    ``torchrun --nproc_per_node N -m dpa_edge.train`` shards a run over N CPU processes.
    """
    from accelerate import Accelerator
    from accelerate.state import AcceleratorState, PartialState

    shared = getattr(AcceleratorState, "_shared_state", {})
    single = not PartialState._shared_state or PartialState().num_processes == 1
    if shared and shared.get("_mixed_precision") != mixed_precision and single:
        AcceleratorState._reset_state()
    # cpu=True on a machine without CUDA: several CPU processes (torchrun) form a gloo group
    return Accelerator(mixed_precision=mixed_precision, cpu=not torch.cuda.is_available())


class NonFiniteLossError(RuntimeError):
    """The loss of a training step was NaN or infinite: the run stops before that step changes any weight.

    Attributes:
        step: the optimizer step whose loss was not finite, counted from 1 (``step - 1`` steps were taken).
        clips: the clips of that step's batch (of every process whose loss was not finite).
        losses: each loss term's value.
    """

    def __init__(self, step: int, clips: Sequence[str], losses: dict[str, float], out: Path | None = None,
                 checkpoint_step: int | None = None) -> None:
        self.step, self.clips, self.losses = step, tuple(clips), dict(losses)
        terms = ", ".join(f"{k} {v:.4g}" for k, v in losses.items())
        listed = ", ".join(self.clips[:10]) + (f", ... {len(self.clips) - 10} more" if len(self.clips) > 10 else "")
        kept = (f"; the checkpoint of step {checkpoint_step} in {out} is kept" if checkpoint_step is not None else
                "; no checkpoint was written")  # fmt: skip
        super().__init__(f"the loss is not finite at step {step} ({terms}) on a batch of the clips {listed}: training "
                         f"stopped before this step changed the weights{kept}. Check those clips, or start again "
                         "with a lower --learning-rate or --mixed-precision no")  # fmt: skip


def load_init(directory: str | Path, config: TrainConfig) -> tuple[dict[str, torch.Tensor], MinMaxNormalizer,
                                                                    tuple[str, ...]]:
    """The weights, normaliser and classes of an exported model folder to fine-tune under `config`.

    The folder's architecture must be the config's: the weights are loaded into a fresh `DanceDecoder`.
    """
    directory = Path(directory)
    classes_path = directory / CLASSES_FILE
    if not classes_path.is_file():
        raise FileNotFoundError(f"no {CLASSES_FILE} in {directory}: `init_from` takes a model folder that "
                                f"`dpa_edge.training.train` exported (weights, config.json, normaliser, classes)")
    model, normalizer = load_model_with_normalizer(directory)
    if normalizer is None:
        raise ValueError(f"{directory} has no normaliser: fine-tuning must keep the model's own normalisation")
    classes = tuple(json.loads(classes_path.read_text()))
    nfeats = model.config.nfeats
    expected = config.model_kwargs(nfeats, len(classes), model.config.sigma_data)
    changed = sorted(k for k, v in expected.items() if model.config.get(k) != v)
    if changed:
        raise ValueError(f"cannot fine-tune {directory} with this config: its model differs in {changed} "
                         f"({', '.join(f'{k}={model.config.get(k)!r}' for k in changed)})")
    return model.state_dict(), normalizer, classes


def _build_run(config: TrainConfig, data: TrainData, out: Path, state: dict[str, Any] | None,
               init_weights: dict[str, torch.Tensor] | None = None) -> _Run:
    """Create the accelerator, model, EMA and optimizer, restored from `state` when resuming.

    `init_weights` (fine-tuning) start the model and its EMA from those weights, with a fresh optimizer.
    """
    accelerator = _accelerator(_resolve_mixed_precision(config.mixed_precision))
    if config.batch_size % accelerator.num_processes:
        raise ValueError(f"`batch_size` {config.batch_size} must be divisible by the "
                         f"{accelerator.num_processes} processes")
    torch.manual_seed(config.seed)
    model = DanceDecoder(**config.model_kwargs(data.features.shape[-1], len(data.classes), data.sigma_data))
    if init_weights is not None:
        model.load_state_dict(init_weights)
    ema = deepcopy(model).requires_grad_(False).eval()
    if state is not None:
        model.load_state_dict(state["model"])
        ema.load_state_dict(state["ema"])
    model, optimizer = accelerator.prepare(model, make_optimizer(model, config))
    ema.to(accelerator.device)
    run = _Run(accelerator, model, ema, optimizer, noise_scheduler(config), data, config, out)
    if state is not None:
        optimizer.load_state_dict(state["optimizer"])  # after prepare: the state follows the parameters' device
        run.step, run.elapsed_s, run.history = state["step"], state["elapsed_s"], list(state["history"])
        run.saved_step = run.step
    return run


def _checkpoint_state(run: _Run) -> dict[str, Any]:
    model = run.accelerator.unwrap_model(run.model)
    return {
        "format": _CHECKPOINT_FORMAT, "step": run.step, "elapsed_s": run.elapsed_s,
        "config": run.config.to_dict(), "classes": list(run.data.classes),
        "normalizer": _normalizer_state(run.data.normalizer), "history": run.history, "data": run.data_record,
        "model": model.state_dict(), "ema": run.ema.state_dict(), "optimizer": run.optimizer.state_dict(),
    }


def _one_step(run: _Run) -> EdgeLosses:
    """Take optimizer step `run.step` (forward, backward, clip, step, EMA) and return its losses."""
    accelerator, config = run.accelerator, run.config
    process = accelerator.process_index
    index = batch_indices(run.step, run.data.labels, config, process, accelerator.num_processes)
    x0 = run.data.features[index].to(accelerator.device)
    labels = run.data.labels[index].to(accelerator.device)
    torch.manual_seed(_stream_seed(config.seed, _STREAM_DROPOUT, run.step, process))  # dropout draws
    generator = torch.Generator().manual_seed(_stream_seed(config.seed, _STREAM_STEP, run.step, process))
    run.model.train()
    losses = training_step(run.model, x0, labels, run.scheduler, config, generator, accelerator.autocast)
    _check_finite(run, losses, index)
    accelerator.backward(losses.total)
    if config.max_grad_norm > 0:
        accelerator.clip_grad_norm_(run.model.parameters(), config.max_grad_norm)
    run.optimizer.step()
    run.optimizer.zero_grad(set_to_none=True)
    update_ema(run.ema, accelerator.unwrap_model(run.model), ema_decay_at(config, run.step))
    run.step += 1
    return losses


def _check_finite(run: _Run, losses: EdgeLosses, index: torch.Tensor) -> None:
    """Raise `NonFiniteLossError` when any process's loss of this step is not finite.

    Every process raises, naming the clips of the processes whose loss was not finite.
    """
    accelerator = run.accelerator
    finite = bool(torch.isfinite(losses.total.detach()).item())
    names = [] if finite or not run.data.clip_names else sorted({run.data.clip_names[i] for i in index.tolist()})
    values = {term: float(getattr(losses, term).detach().float()) for term in LOSS_TERMS}
    if accelerator.num_processes > 1:
        flags = torch.tensor([0.0 if finite else 1.0], device=accelerator.device)
        if accelerator.reduce(flags, "sum").item() == 0:
            return
        from accelerate.utils import gather_object

        names = sorted(set(gather_object(names)))
    elif finite:
        return
    raise NonFiniteLossError(run.step + 1, names, values, run.out, run.saved_step)


@contextmanager
def _stop_on_signals(flag: dict[str, bool]):
    """Turn SIGTERM and SIGINT into `flag["stop"] = True` for the duration (main thread only)."""
    def handler(signum, frame):
        flag["stop"] = True

    previous = {}
    if _in_main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            previous[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _loop(run: _Run, total_steps: int, deadline: float | None, quiet: bool) -> str:
    """Run steps until `total_steps`, the wall-clock `deadline` or a signal; return why it stopped."""
    config, flag = run.config, {"stop": False}
    sums, count = torch.zeros(len(LOSS_TERMS)), 0
    started = time.monotonic() - run.elapsed_s
    bar = tqdm(total=total_steps, initial=run.step, disable=quiet or not run.accelerator.is_main_process,
               desc="training", dynamic_ncols=True)
    reason = "completed"
    with _stop_on_signals(flag), bar:
        while run.step < total_steps:
            losses = _one_step(run)
            values = torch.stack([getattr(losses, term).detach().float() for term in LOSS_TERMS])
            sums += run.accelerator.reduce(values, "mean").cpu()
            count += 1
            run.elapsed_s = time.monotonic() - started
            if count == config.log_every or run.step == total_steps:
                run.history.append({"step": run.step, "elapsed_s": round(run.elapsed_s, 3),
                                    **{term: float(v) / count for term, v in zip(LOSS_TERMS, sums)}})
                bar.set_postfix(loss=f"{run.history[-1]['total']:.4f}")
                sums, count = torch.zeros(len(LOSS_TERMS)), 0
            bar.update(1)
            if run.step % config.checkpoint_every == 0:
                _save(run)
            timed_out = deadline is not None and time.monotonic() >= deadline
            if run.step < total_steps and (flag["stop"] or timed_out):
                reason = "signal" if flag["stop"] else "time_limit"
                break
    if count:  # a run stopped between two log entries: its last steps get an entry of their own
        run.history.append({"step": run.step, "elapsed_s": round(run.elapsed_s, 3),
                            **{term: float(v) / count for term, v in zip(LOSS_TERMS, sums)}})
    return reason


def _save(run: _Run) -> None:
    run.accelerator.wait_for_everyone()
    if run.accelerator.is_main_process:
        save_checkpoint(run.out / CHECKPOINT_FILE, _checkpoint_state(run))
    run.saved_step = run.step


def final_losses(history: Sequence[dict[str, float]], last: int = 10) -> dict[str, float]:
    """Mean of each loss term over the last `last` history entries (empty before any step)."""
    tail = list(history)[-last:]
    return {term: sum(h[term] for h in tail) / len(tail) for term in LOSS_TERMS} if tail else {}


def train(config: TrainConfig, out: str | Path, *, windows: WindowSet | None = None, resume: bool = False,
          init_from: str | Path | None = None, max_minutes: float | None = None, quiet: bool = False,
          aist_dir: str | None = None, amass_dir: str | None = None, humanml3d_index: str | None = None,
          classes: Sequence[str] | None = None, command: str | None = None,
          report: Callable[[str], None] | None = print) -> TrainResult:
    """Train (or resume) a class-conditioned `DanceDecoder` and export its EMA weights to `out`/model.

    Args:
        config: the run's settings.
        out: the output directory (see the module docstring for its layout).
        windows: training windows; default `config.dataset`'s training split (`dpa_edge.data.sources`).
        resume: continue from `out`/training_state.pt (its model, EMA, optimizer and step).
        init_from: fine-tune an exported model folder (same architecture): its weights start the model and
            the EMA, its normaliser is kept, the optimizer and the step count start afresh.
        max_minutes: stop after this much wall time (this session), with a checkpoint and an export.
        quiet: no progress bar.
        aist_dir: AIST++ motions folder of the ``aist_amass`` data set.
        amass_dir: AMASS folder of the ``aist_amass`` data set.
        humanml3d_index: HumanML3D's ``index.csv``: its AMASS subsequences (from `amass_dir`) instead of whole files.
        classes: train on these classes of the data only (default: all it has).
        command: the command line to record in the model's training.json.
        report: where the data summary, its warnings and notes go (a line at a time; None: nowhere).

    Returns:
        A `TrainResult`. SIGTERM / SIGINT also stop the run cleanly, with a checkpoint and an export.

    Raises:
        ValueError: a bad setting, unusable data (a class without a training window, no window at all, NaN or
            infinite values), a run already in `out` without `resume`; nothing is written then.
        NonFiniteLossError: a step's loss was not finite (the checkpoints written before it stay).
    """
    out = Path(out)
    checkpoint_path = out / CHECKPOINT_FILE
    if resume and init_from is not None:
        raise ValueError("`resume` continues this run's own checkpoint and `init_from` starts a new run from a "
                         "model folder: pass one of them")
    state = load_checkpoint(checkpoint_path) if resume else None
    if state is None and checkpoint_path.exists():
        raise ValueError(f"{out} already holds a run ({CHECKPOINT_FILE}); pass --resume or choose another --out")
    main_process = int(os.environ.get("RANK", "0")) == 0
    say = (report or (lambda line: None)) if main_process else (lambda line: None)
    spec = None
    if windows is None:
        spec = data_spec(config, aist_dir, amass_dir, humanml3d_index, classes)
        split = load_training_data(spec, say)
        windows, summary = split.train, split.summary
    else:
        if any(v is not None for v in (aist_dir, amass_dir, humanml3d_index, classes)):
            raise ValueError("pass `windows` or the data's folders and classes, not both")
        summary = summarize_windows(windows, stride=config.stride)
        say(summary.table())
        check_trainable(summary)
    if config.num_classes is None:
        say(f"classes: {len(windows.classes)} from the data ({', '.join(windows.classes)}); --num-classes N "
            "insists on a number")  # fmt: skip
    normalizer = _normalizer_from_state(state["normalizer"]) if state is not None else None
    init_weights = None
    if init_from is not None:
        init_weights, normalizer, init_classes = load_init(init_from, config)
        if init_classes != tuple(windows.classes):
            raise ValueError(f"the model in {init_from} has classes {list(init_classes)} but the data has "
                             f"{list(windows.classes)}")
    data = prepare_data(windows, config, normalizer)
    config = replace(config, num_classes=len(data.classes))
    if state is not None:
        _check_same_data(state, data.classes, spec)
        check_resumable(TrainConfig.from_dict(state["config"]), config)
    run = _build_run(config, data, out, state, init_weights)
    run.data_record = None if spec is None else spec.to_dict()
    if run.accelerator.is_main_process:
        _write_summary(out, summary, spec)
    total = config.total_steps(len(data.labels))
    deadline = None if max_minutes is None else time.monotonic() + 60.0 * max_minutes
    start_step, session_start = run.step, time.monotonic()
    reason = _loop(run, total, deadline, quiet) if run.step < total else "completed"
    session_s = time.monotonic() - session_start
    if run.step > start_step and run.step % config.checkpoint_every:
        _save(run)
    metadata = _metadata(run, reason, total, run.step - start_step, session_s, command)
    metadata["data"] = None if spec is None else spec.to_dict()
    metadata["data_summary"] = summary.to_dict()
    if init_from is not None:
        metadata["init_from"] = str(init_from)
    result = TrainResult(run.step, reason, run.elapsed_s, metadata["final_losses"], out / MODEL_SUBDIR,
                         out / LOG_FILE)
    if run.accelerator.is_main_process:
        export_model(out / MODEL_SUBDIR, run.ema, data, config, metadata)
        (out / LOG_FILE).write_text(json.dumps({**metadata, "config": config.to_dict(),
                                                "history": run.history}, indent=2) + "\n")
        plot_losses(run.history, out / CURVE_FILE)
    return result


def _check_same_data(state: dict[str, Any], classes: Sequence[str], spec: DataSpec | None) -> None:
    """Refuse to resume on other classes or other data than the checkpoint's (where it recorded its data)."""
    if list(state["classes"]) != list(classes):
        raise ValueError(f"cannot resume: the checkpoint was trained on classes {list(state['classes'])}, the data "
                         f"gives {list(classes)}")  # fmt: skip
    saved, now = state.get("data"), None if spec is None else spec.to_dict()
    if saved is not None and now is not None and saved != now:
        changed = sorted(k for k in saved if saved.get(k) != now.get(k))
        raise ValueError(f"cannot resume: the data differs from the checkpoint's in {changed} "
                         f"({', '.join(f'{k}={saved.get(k)!r}' for k in changed)})")  # fmt: skip


def _write_summary(out: Path, summary: DataSummary, spec: DataSpec | None) -> None:
    """``data_summary.txt`` (the table and its warnings) and ``data_summary.json`` (with the data's spec)."""
    out.mkdir(parents=True, exist_ok=True)
    lines = [summary.table(), *(f"warning: {w}" for w in summary.warnings())]
    (out / f"{SUMMARY_FILE}.txt").write_text("\n".join(lines) + "\n")
    record = {"data": None if spec is None else spec.to_dict(), **summary.to_dict()}
    (out / f"{SUMMARY_FILE}.json").write_text(json.dumps(record, indent=2) + "\n")


def _metadata(run: _Run, reason: str, total: int, session_steps: int, session_s: float,
              command: str | None) -> dict[str, Any]:
    """The training facts recorded beside the model and in the JSON log."""
    return {
        "steps": run.step, "planned_steps": total, "stop_reason": reason, "wall_time_s": round(run.elapsed_s, 1),
        "final_losses": final_losses(run.history), "train_windows_augmented": len(run.data.labels),
        "class_counts": run.data.counts, "classes": list(run.data.classes),
        "epochs": round(run.step / steps_per_epoch(len(run.data.labels), run.config.batch_size), 2),
        "session_steps_per_s": round(session_steps / session_s, 3) if session_s > 0 else None,
        "device": str(run.accelerator.device), "num_processes": run.accelerator.num_processes,
        "mixed_precision": run.accelerator.mixed_precision, "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__, "command": command,
    }


def plot_losses(history: Sequence[dict[str, float]], path: str | Path) -> Path | None:
    """Plot every loss term against the step (log scale) to a PNG; nothing without history."""
    if not history:
        return None
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    steps = [h["step"] for h in history]
    figure, axis = plt.subplots(figsize=(7, 4))
    for term in LOSS_TERMS:
        axis.plot(steps, [max(h[term], 1e-8) for h in history], label=term, linewidth=1.5 if term == "total" else 1)
    axis.set(xlabel="optimizer step", ylabel="loss (weighted)", yscale="log", title="EDGE objective")
    axis.legend()
    figure.tight_layout()
    path = Path(path)
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return path
