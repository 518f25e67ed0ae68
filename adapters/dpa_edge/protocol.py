"""The evaluation protocol and seam metrics (`dpa_edge.evaluation.protocol`) under their short path."""

from dpa_edge.evaluation.protocol import *  # noqa: F403
from dpa_edge.evaluation.protocol import __all__  # noqa: F401
