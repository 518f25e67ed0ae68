"""EDGE motion adapter for dpa-guidance: model, SMPL kinematics, data, training, metrics, CLI."""

import importlib
from importlib.metadata import PackageNotFoundError, version

from dpa_edge.generation.preset import SamplingPreset, edge_preset, edge_scheduler
from dpa_edge.generation.sampler import NULL_CLASS, edge_sampling_preset, make_model_fn, null_condition
from dpa_edge.model.checkpoint import load_edge_checkpoint, load_model_with_normalizer, save_model_with_normalizer
from dpa_edge.model.network import DanceDecoder
from dpa_edge.model.representation import FPS, ROOT_CHANNELS, MinMaxNormalizer, features_to_motion, motion_to_features
from dpa_edge.model.skeleton import SMPL_22, SMPL_24, forward_kinematics

_LAZY = {"MotionTransitionOutput": "pipeline", "MotionTransitionPipeline": "pipeline",
         "EdgeLossConfig": "training.losses", "edge_loss": "training.losses"}
"""Names imported from their module on first use: the pipeline (diffusers' pipeline machinery) and training's loss,
so that sampling loads no training code."""


def __getattr__(name: str) -> object:
    """Import a `_LAZY` name from its module on first use."""
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


try:
    __version__ = version("dpa-guidance")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0"

__all__ = [
    "FPS",
    "NULL_CLASS",
    "ROOT_CHANNELS",
    "SMPL_22",
    "SMPL_24",
    "SamplingPreset",
    "DanceDecoder",
    "EdgeLossConfig",
    "MinMaxNormalizer",
    "MotionTransitionOutput",
    "MotionTransitionPipeline",
    "edge_loss",
    "edge_preset",
    "edge_sampling_preset",
    "edge_scheduler",
    "features_to_motion",
    "forward_kinematics",
    "load_edge_checkpoint",
    "load_model_with_normalizer",
    "make_model_fn",
    "motion_to_features",
    "null_condition",
    "save_model_with_normalizer",
    "__version__",
]
