"""Options that several ``dpa-motion`` subcommands take, defined once so that they mean the same everywhere."""

from __future__ import annotations

import argparse
from pathlib import Path

from dpa_edge.generation.waypoints import split_timeline

__all__ = ["DTYPES", "MODEL_HELP", "QUIET_HELP", "SEED_HELP", "add_data_options", "add_model_option",
           "add_quiet_option", "add_seed_option", "add_speed_options", "parse_timeline_arg"]

MODEL_HELP = "model directory (default: the shipped model)"
SEED_HELP = "random seed (default %(default)s): the same seed gives every method the same noise"
QUIET_HELP = "no progress bars or messages"
DTYPES = ("float32", "bfloat16")
"""The choices of ``--dtype``: the model's own float32, or bfloat16 autocast of its calls (`dpa_edge.model.compile`)."""


def add_model_option(parser: argparse.ArgumentParser) -> None:
    """``--model DIR``: a model folder (`dpa_edge.model.pretrained`), default the shipped model."""
    parser.add_argument("--model", type=Path, help=MODEL_HELP)


def add_data_options(parser: argparse.ArgumentParser) -> None:
    """``--aist-dir``, ``--amass-dir``, ``--humanml3d-index``: where a trained model's own data is now.

    Default: the folders recorded in the model's ``training.json``; given ones replace them all
    (`dpa_edge.data.load_model_windows`).
    """
    data = parser.add_argument_group("the model's own data (default: the folders its training.json records)")
    data.add_argument("--aist-dir", metavar="DIR", help="AIST++'s motions/ folder the model was trained on")
    data.add_argument("--amass-dir", metavar="DIR", help="the AMASS folder the model was trained on")
    data.add_argument("--humanml3d-index", metavar="CSV", help="HumanML3D's index.csv the model was trained with "
                                                               "(its AMASS subsequences, of --amass-dir)")


def add_speed_options(parser: argparse.ArgumentParser) -> None:
    """``--compile`` and ``--dtype``: the model compiled, its calls autocast (`dpa_edge.model.compile`; both opt-in)."""
    parser.add_argument("--compile", action="store_true",
                        help="compile the model with torch.compile (minutes the first time, then cached; outputs "
                             "within float rounding of the eager model's); without a C++ compiler it runs eagerly")
    parser.add_argument("--dtype", choices=DTYPES, default=DTYPES[0],
                        help="the model's arithmetic (default %(default)s); bfloat16 (autocast) only where the "
                             "device computes it natively (a CPU with AVX512-BF16 or AMX, or a CUDA GPU)")


def add_seed_option(parser: argparse.ArgumentParser) -> None:
    """``--seed S`` (default 0): seeds the initial and per-step noise."""
    parser.add_argument("--seed", type=int, default=0, help=SEED_HELP)


def add_quiet_option(parser: argparse.ArgumentParser, help: str = QUIET_HELP) -> None:
    """``--quiet``: no progress bars or messages (`help` says what is still printed, if anything)."""
    parser.add_argument("--quiet", action="store_true", help=help)


def parse_timeline_arg(text: str) -> tuple[tuple[str, ...], tuple[int, ...] | None]:
    """A ``--timeline`` argument type (`split_timeline`): names and segments (None for ``a,b,c``).

    ``"a,b,c"`` -> names and None; ``"a:0,b:2,c:4"`` -> names and segments; an argparse error (exit code 2) if it
    is malformed.
    """
    try:
        return split_timeline(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
