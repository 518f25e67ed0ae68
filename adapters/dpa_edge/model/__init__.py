"""The model wing: the network, the motion representation, the skeleton, rotations and model folders."""

from dpa_edge.model.network import DanceDecoder

DanceDecoder.__module__ = __name__  # its public path: a saved pipeline's model_index.json names it dpa_edge.model

__all__ = ["DanceDecoder"]
