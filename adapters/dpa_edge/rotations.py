"""Rotation conversions (`dpa_edge.model.rotations`) under their short path."""

from dpa_edge.model.rotations import *  # noqa: F403
from dpa_edge.model.rotations import __all__  # noqa: F401
