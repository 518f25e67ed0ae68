"""``python -m dpa_edge.evaluate``: the comparison (`dpa_edge.evaluation.compare`) under its short path."""

import sys

from dpa_edge.evaluation.compare import *  # noqa: F403
from dpa_edge.evaluation.compare import __all__, main  # noqa: F401

if __name__ == "__main__":
    sys.exit(main())
