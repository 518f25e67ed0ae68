"""EDGE motion adapter for dpa-guidance: model, SMPL kinematics, data, training, metrics, CLI."""

import importlib
from importlib.metadata import PackageNotFoundError, version

_LAZY = {
    "load_edge_checkpoint": "model.checkpoint", "load_model_with_normalizer": "model.checkpoint",
    "save_model_with_normalizer": "model.checkpoint", "EdgeLossConfig": "training.losses",
    "edge_loss": "training.losses", "DanceDecoder": "model.network", "FPS": "model.representation",
    "ROOT_CHANNELS": "model.representation", "MinMaxNormalizer": "model.representation",
    "features_to_motion": "model.representation", "motion_to_features": "model.representation",
    "NULL_CLASS": "generation.sampler", "edge_sampling_preset": "generation.sampler",
    "make_model_fn": "generation.sampler", "null_condition": "generation.sampler", "SMPL_22": "model.skeleton",
    "SMPL_24": "model.skeleton", "forward_kinematics": "model.skeleton", "SamplingPreset": "generation.preset",
    "edge_preset": "generation.preset", "edge_scheduler": "generation.preset",
    "MotionTransitionOutput": "pipeline", "MotionTransitionPipeline": "pipeline",
}
"""Every public name and its module, imported on first use: ``import dpa_edge`` (and ``dpa-motion --help``,
`dpa_edge.__main__`) imports neither torch nor diffusers until a name that needs them is used."""


def __getattr__(name: str) -> object:
    """Import a `_LAZY` name from its module on first use."""
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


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
