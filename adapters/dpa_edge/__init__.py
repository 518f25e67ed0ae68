"""EDGE motion adapter for dpa-guidance: model, SMPL kinematics, data, training, metrics, CLI."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("dpa-guidance")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0"

__all__ = ["__version__"]
