"""The model wing: the network, the motion representation, the skeleton, rotations and model folders."""

import importlib

__all__ = ["DanceDecoder"]


def __getattr__(name: str) -> object:
    """`DanceDecoder` on first use: ``dpa_edge.model.folder`` (the layout) imports without torch."""
    if name == "DanceDecoder":
        return importlib.import_module(".network", __name__).DanceDecoder
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
