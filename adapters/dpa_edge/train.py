"""``python -m dpa_edge.train``: training (`dpa_edge.training.train`) under its short path."""

import sys

from dpa_edge.training.train import *  # noqa: F403
from dpa_edge.training.train import __all__, main  # noqa: F401

if __name__ == "__main__":
    sys.exit(main())
