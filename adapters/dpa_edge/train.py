"""``python -m dpa_edge.train``: training (`dpa_edge.training.train`) under its short path."""

import sys

from dpa_edge.training.command import add_train_arguments, build_parser, config_from_args, main, run_from_args
from dpa_edge.training.train import *  # noqa: F403
from dpa_edge.training.train import __all__ as _TRAIN_NAMES

__all__ = [*_TRAIN_NAMES, "add_train_arguments", "build_parser", "config_from_args", "main", "run_from_args"]

if __name__ == "__main__":
    sys.exit(main())
