"""Options that several ``dpa-motion`` subcommands take, defined once so that they mean the same everywhere."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["MODEL_HELP", "QUIET_HELP", "SEED_HELP", "add_model_option", "add_quiet_option", "add_seed_option"]

MODEL_HELP = "model directory (default: the shipped model)"
SEED_HELP = "random seed (default %(default)s): the same seed gives every method the same noise"
QUIET_HELP = "no progress bars or messages"


def add_model_option(parser: argparse.ArgumentParser) -> None:
    """``--model DIR``: a model folder (`dpa_edge.pretrained`), default the shipped model."""
    parser.add_argument("--model", type=Path, help=MODEL_HELP)


def add_seed_option(parser: argparse.ArgumentParser) -> None:
    """``--seed S`` (default 0): seeds the initial and per-step noise."""
    parser.add_argument("--seed", type=int, default=0, help=SEED_HELP)


def add_quiet_option(parser: argparse.ArgumentParser, help: str = QUIET_HELP) -> None:
    """``--quiet``: no progress bars or messages (`help` says what is still printed, if anything)."""
    parser.add_argument("--quiet", action="store_true", help=help)
