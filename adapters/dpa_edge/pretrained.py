"""The pretrained default model that ships with `dpa_edge`, and loading of user-trained models.

A model directory (what ``python -m dpa_edge.train`` exports to ``OUT/model``) holds the EMA weights
(``diffusion_pytorch_model.safetensors`` + ``config.json``, diffusers layout), ``normalizer.safetensors``,
``classes.json`` (class names in id order) and ``training.json`` (the `TrainConfig` and the run's facts).
The shipped default lives in `DEFAULT_MODEL_DIR` with its ``MODEL_CARD.md``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from dpa_edge.checkpoint import load_model_with_normalizer
from dpa_edge.model import DanceDecoder
from dpa_edge.representation import NORMALIZER_FILENAME, MinMaxNormalizer
from dpa_edge.train import CLASSES_FILE, TRAINING_FILE, TrainConfig

__all__ = ["DEFAULT_MODEL_DIR", "MODEL_FILES", "DefaultModel", "PretrainedModel", "load_default", "load_pretrained"]

DEFAULT_MODEL_DIR = Path(__file__).with_name("pretrained") / "default"
MODEL_FILES = ("config.json", "diffusion_pytorch_model.safetensors", NORMALIZER_FILENAME, CLASSES_FILE, TRAINING_FILE)


@dataclass(frozen=True)
class PretrainedModel:
    """A trained class-conditioned model with everything needed to sample and decode it.

    Attributes:
        model: the `DanceDecoder` (EMA weights), in eval mode.
        normalizer: maps features to the model's [-1, 1] space and back.
        classes: class names; the model's class id ``i`` is ``classes[i]``.
        config: the `TrainConfig` it was trained with.
        metadata: the run's facts from ``training.json`` (steps, wall time, final losses, command, ...).
        directory: where it was loaded from.
    """

    model: DanceDecoder
    normalizer: MinMaxNormalizer
    classes: tuple[str, ...]
    config: TrainConfig
    metadata: dict[str, Any]
    directory: Path

    def class_id(self, name: str) -> int:
        """The model's id of class `name`."""
        if name not in self.classes:
            raise ValueError(f"`name` must be one of {list(self.classes)}, got {name!r}")
        return self.classes.index(name)


DefaultModel = PretrainedModel
"""The type `load_default` returns (the same as `load_pretrained`'s)."""


def load_pretrained(directory: str | Path, device: str | torch.device = "cpu") -> PretrainedModel:
    """Load a model directory exported by ``dpa_edge.train`` (layout in the module docstring).

    Args:
        directory: the model directory.
        device: where to put the model.

    Returns:
        A `PretrainedModel`, the model in eval mode on `device`.
    """
    directory = Path(directory)
    missing = [name for name in MODEL_FILES if not (directory / name).is_file()]
    if missing:
        raise FileNotFoundError(f"{directory} is not a dpa_edge model directory: missing {missing} "
                                f"(a model directory holds {list(MODEL_FILES)})")
    try:
        model, normalizer = load_model_with_normalizer(directory)
        classes = tuple(json.loads((directory / CLASSES_FILE).read_text()))
        training = json.loads((directory / TRAINING_FILE).read_text())
        config = TrainConfig.from_dict(training.pop("config"))
    except (OSError, ValueError, KeyError, TypeError, RuntimeError) as error:
        raise ValueError(f"{directory}: the model directory is corrupt or incomplete ({error})") from error
    if model.config.num_classes != len(classes):
        raise ValueError(f"{directory}: the model has {model.config.num_classes} classes but {CLASSES_FILE} "
                         f"lists {len(classes)}")
    return PretrainedModel(model.to(device).eval(), normalizer, classes, config, training, directory)


def load_default(device: str | torch.device = "cpu") -> DefaultModel:
    """Load the shipped default model from `DEFAULT_MODEL_DIR` (see its MODEL_CARD.md)."""
    if not DEFAULT_MODEL_DIR.is_dir():
        raise FileNotFoundError(f"the default model is missing: no directory {DEFAULT_MODEL_DIR}; reinstall "
                                "dpa-guidance or train one with `python -m dpa_edge.train --config default`")
    return load_pretrained(DEFAULT_MODEL_DIR, device)
