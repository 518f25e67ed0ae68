"""The SMPL skeleton and forward kinematics (`dpa_edge.model.skeleton`) under its short path."""

from dpa_edge.model.skeleton import *  # noqa: F403
from dpa_edge.model.skeleton import __all__  # noqa: F401
