"""The motion metrics (`dpa_edge.evaluation.metrics`) under their short path."""

from dpa_edge.evaluation.metrics import *  # noqa: F403
from dpa_edge.evaluation.metrics import __all__  # noqa: F401
