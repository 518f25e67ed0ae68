"""A run's resumable checkpoint, written atomically, and the model folder it exports."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from typing import IO, Any

import torch

from dpa_edge.model.checkpoint import save_model_with_normalizer
from dpa_edge.model.folder import CLASSES_FILE, TRAINING_FILE
from dpa_edge.model.network import DanceDecoder
from dpa_edge.model.recipe import (  # re-exported: the recipe is training's configuration
    TrainConfig,
)
from dpa_edge.model.representation import MinMaxNormalizer
from dpa_edge.training.data import TrainData

_CHECKPOINT_FORMAT = 1
# Fields that may change when a run is resumed: how long it runs and how often it reports.
_RESUMABLE_CHANGES = ("epochs", "max_steps", "checkpoint_every", "log_every")


def write_atomic(path: str | Path, write: Callable[[IO[bytes]], None]) -> Path:
    """Write a file through `write(handle)` into a temporary file beside it, then `os.replace` it into place.

    A failure at any point leaves the previous file untouched and removes the temporary file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(temporary, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)
    return path


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> Path:
    """Save the resumable training state atomically (see `write_atomic`)."""
    return write_atomic(path, lambda handle: torch.save(state, handle))


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a checkpoint written by `save_checkpoint` (weights-only unpickling) and check its format."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}; drop --resume to start a new run")
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, dict) or state.get("format") != _CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a dpa_edge training checkpoint (format {_CHECKPOINT_FORMAT})")
    return state


def _normalizer_state(normalizer: MinMaxNormalizer) -> dict[str, Any]:
    return {"scale": normalizer.scale, "offset": normalizer.offset, "data_min": normalizer.data_min,
            "data_max": normalizer.data_max, "feature_range": list(normalizer.feature_range),
            "clip": normalizer.clip, "root_velocity": normalizer.root_velocity}


def _normalizer_from_state(state: dict[str, Any]) -> MinMaxNormalizer:
    return MinMaxNormalizer(state["scale"], state["offset"], state["data_min"], state["data_max"],
                            tuple(state["feature_range"]), state["clip"], state.get("root_velocity", False))


def check_resumable(saved: TrainConfig, config: TrainConfig) -> None:
    """Refuse to resume with a config that differs in anything but the run length and reporting."""
    changed = [f.name for f in fields(TrainConfig)
               if f.name not in _RESUMABLE_CHANGES and getattr(saved, f.name) != getattr(config, f.name)]
    if changed:
        raise ValueError(f"cannot resume: the config differs from the checkpoint's in {changed} "
                         f"(only {list(_RESUMABLE_CHANGES)} may change)")


def export_model(directory: str | Path, model: DanceDecoder, data: TrainData, config: TrainConfig,
                 metadata: dict[str, Any]) -> Path:
    """Write the model directory: safetensors + config.json, normaliser, classes.json, training.json.

    The files go into a temporary sibling directory first, which then replaces `directory`.
    """
    directory = Path(directory)
    staging = directory.with_name(f".{directory.name}.{os.getpid()}.tmp")
    shutil.rmtree(staging, ignore_errors=True)
    save_model_with_normalizer(model, data.normalizer, staging)
    (staging / CLASSES_FILE).write_text(json.dumps(list(data.classes), indent=2) + "\n")
    training = {"config": config.to_dict(), **metadata}
    (staging / TRAINING_FILE).write_text(json.dumps(training, indent=2) + "\n")
    old = directory.with_name(f".{directory.name}.{os.getpid()}.old")
    if directory.exists():
        os.replace(directory, old)
    os.replace(staging, directory)
    shutil.rmtree(old, ignore_errors=True)
    return directory
