"""The pretrained default model that ships with `dpa_edge`, and loading of user-trained models.

A model directory (what ``python -m dpa_edge.train`` exports to ``OUT/model``) holds the EMA weights
(``diffusion_pytorch_model.safetensors`` + ``config.json``, diffusers layout), ``normalizer.safetensors``,
``classes.json`` (class names in id order) and ``training.json`` (the `TrainConfig` and the run's facts).
The shipped default lives in `DEFAULT_MODEL_DIR` with its ``MODEL_CARD.md``. A directory with a corrupt
file is refused with `dpa_edge.io.readers.MotionFileError` naming that file and the problem.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from dpa_edge.checks import UsageError, check_choice
from dpa_edge.io.readers import MotionFileError, read_text, reading
from dpa_edge.model.checkpoint import load_model_with_normalizer
from dpa_edge.model.folder import CLASSES_FILE, DEFAULT_MODEL_DIR, MODEL_FILES, TRAINING_FILE
from dpa_edge.model.network import DanceDecoder
from dpa_edge.model.recipe import TrainConfig
from dpa_edge.model.representation import MinMaxNormalizer

__all__ = ["DEFAULT_MODEL_DIR", "MODEL_FILES", "DefaultModel", "PretrainedModel", "load_default", "load_motion_model",
           "load_pretrained"]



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
        return self.classes.index(check_choice("name", name, list(self.classes)))


DefaultModel = PretrainedModel
"""The type `load_default` returns (the same as `load_pretrained`'s)."""


def load_pretrained(directory: str | Path | None, device: str | torch.device = "cpu") -> PretrainedModel:
    """Load a model directory exported by ``dpa_edge.training.train`` (layout in the module docstring).

    Args:
        directory: the model directory; None: the shipped default (`load_default`).
        device: where to put the model.

    Returns:
        A `PretrainedModel`, the model in eval mode on `device`.

    Raises:
        FileNotFoundError: the directory does not exist, or a file of `MODEL_FILES` is missing (all are listed).
        MotionFileError: naming the corrupt file (empty, truncated, not JSON / safetensors, NaN weights, the
            wrong content) and saying the directory is corrupt or incomplete.
    """
    if directory is None:
        return load_default(device)
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"model directory {str(directory)!r} does not exist")
    missing = [name for name in MODEL_FILES if not (directory / name).is_file()]
    if missing:
        raise FileNotFoundError(f"{directory} is not a dpa_edge model directory: missing {missing} "
                                f"(a model directory holds {list(MODEL_FILES)})")
    try:
        model, normalizer = load_model_with_normalizer(directory)
        classes = _read_json(directory / CLASSES_FILE, list, "a JSON list of class names")
        if not classes or not all(isinstance(c, str) for c in classes) or len(set(classes)) != len(classes):
            raise MotionFileError(directory / CLASSES_FILE, f"must list distinct class names, got {classes!r:.80}")
        training = _read_json(directory / TRAINING_FILE, dict, "a JSON object with the run's 'config'")
        with reading(directory / TRAINING_FILE, "the training record of dpa_edge.training.train"):
            config = TrainConfig.from_dict(training.pop("config"))
        if model.config.num_classes != len(classes):
            raise MotionFileError(directory / CLASSES_FILE, f"lists {len(classes)} classes but the model has "
                                                            f"{model.config.num_classes}")  # fmt: skip
    except MotionFileError as error:
        raise MotionFileError(error.path, f"the model directory is corrupt or incomplete: {error.problem}") from error
    return PretrainedModel(model.to(device).eval(), normalizer, tuple(classes), config, training, directory)


def _read_json(path: Path, kind: type, what: str) -> Any:
    """The JSON value of a model directory's file, refused unless it is a `kind` (list or dict)."""
    with reading(path, what):
        value = json.loads(read_text(path, path.name))
    if not isinstance(value, kind):
        raise MotionFileError(path, f"must hold {what}, got a JSON {type(value).__name__}")
    return value


def load_default(device: str | torch.device = "cpu") -> DefaultModel:
    """Load the shipped default model from `DEFAULT_MODEL_DIR` (see its MODEL_CARD.md)."""
    if not DEFAULT_MODEL_DIR.is_dir():
        raise FileNotFoundError(f"the default model is missing: no directory {DEFAULT_MODEL_DIR}; reinstall "
                                "dpa-guidance or train one with `python -m dpa_edge.train --config default`")
    return load_pretrained(DEFAULT_MODEL_DIR, device)


def load_motion_model(directory: str | Path | None = None) -> PretrainedModel:
    """Load a model folder (`dpa_edge.model.folder`), or the shipped default with ``None``, for a person.

    Raises:
        UsageError: naming the directory, when it is missing, incomplete, unreadable or not class-conditioned.
    """
    hint = " (the shipped model is missing: reinstall dpa-guidance, or pass --model DIR)" if directory is None else ""
    directory = DEFAULT_MODEL_DIR if directory is None else Path(directory)
    try:
        loaded = load_pretrained(directory)
    except (FileNotFoundError, ValueError) as error:  # these name the directory already
        raise UsageError(f"{error}{hint if not directory.is_dir() else ''}") from None
    except Exception as error:  # a corrupt file fails in many ways (JSON, safetensors, shapes): name the directory
        raise UsageError(f"cannot load the model in {str(directory)!r}: {error}") from error
    if not loaded.model.is_class_conditional:
        raise UsageError(f"the model in {str(directory)!r} is conditioned on features, not on classes")
    return loaded
