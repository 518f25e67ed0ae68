"""Loading EDGE's original ``checkpoint.pt`` safely, and saving/loading a model with its normaliser.

EDGE saves ``torch.save({"ema_state_dict", "model_state_dict", "optimizer_state_dict", "normalizer"})``
where ``normalizer`` is a pickled ``dataset.preprocess.Normalizer`` holding a ``dataset.scaler.MinMaxScaler``.
`load_edge_checkpoint` unpickles with torch's weights-only unpickler, which builds only tensors and plain
containers, plus exactly those two class paths mapped onto inert stand-ins here; any other pickled object
(a class, a function such as ``os.system``) is refused before it runs.

A file that is not such a checkpoint or model directory (empty, truncated, not a zip / safetensors / JSON,
missing keys, wrong shapes, NaN or infinite weights or statistics) is refused with
`dpa_edge.io.readers.MotionFileError` naming the file and the problem.
"""

from __future__ import annotations

import json
import pickle
import re
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from diffusers.utils import CONFIG_NAME, SAFETENSORS_WEIGHTS_NAME
from safetensors import safe_open

from dpa_edge.checks import check_choice
from dpa_edge.io.readers import MotionFileError, read_text, reading
from dpa_edge.model.network import DanceDecoder
from dpa_edge.model.representation import NORMALIZER_FILENAME, MinMaxNormalizer

__all__ = [
    "EDGE_NORMALIZER_CLASS",
    "EDGE_SCALER_CLASS",
    "infer_edge_config",
    "load_edge_checkpoint",
    "load_model_with_normalizer",
    "save_model_with_normalizer",
]

EDGE_NORMALIZER_CLASS = "dataset.preprocess.Normalizer"
EDGE_SCALER_CLASS = "dataset.scaler.MinMaxScaler"

_STATE_DICT_KEYS = {"ema": "ema_state_dict", "model": "model_state_dict"}
_SCALER_FIELDS = ("scale_", "min_", "data_min_", "data_max_", "feature_range", "clip")
_DECODER_LAYER = re.compile(r"^seqTransDecoder\.stack\.(\d+)\.")


class _PickledNormalizer:
    """Inert stand-in for EDGE's ``dataset.preprocess.Normalizer``: receives its pickled attributes only."""


class _PickledScaler:
    """Inert stand-in for EDGE's ``dataset.scaler.MinMaxScaler``: receives its pickled attributes only."""


_ALLOWED_CLASSES = [(_PickledNormalizer, EDGE_NORMALIZER_CLASS), (_PickledScaler, EDGE_SCALER_CLASS)]


def load_edge_checkpoint(
    path: str | Path, which: str = "ema", num_heads: int = 8, dropout: float = 0.1
) -> tuple[DanceDecoder, MinMaxNormalizer]:
    """Load an original EDGE ``checkpoint.pt`` strictly into a `DanceDecoder` and a `MinMaxNormalizer`.

    Sizes are inferred from the state dict; the head count cannot be, so it is an argument.

    Args:
        path: the ``checkpoint.pt`` file.
        which: ``"ema"`` (EDGE's inference weights) or ``"model"`` (the raw training weights).
        num_heads: attention heads (EDGE: 8).
        dropout: dropout of the rebuilt model (EDGE: 0.1; irrelevant in eval mode).

    Returns:
        ``(model, normalizer)``, the model in eval mode on the CPU.
    """
    check_choice("which", which, sorted(_STATE_DICT_KEYS))
    checkpoint = _read_checkpoint(Path(path))
    state_dict = checkpoint[_STATE_DICT_KEYS[which]]
    if not isinstance(state_dict, dict):
        raise MotionFileError(path, f"`{_STATE_DICT_KEYS[which]}` is a {type(state_dict).__name__}, not a state dict")
    with reading(path, "an EDGE checkpoint"):  # sizes a corrupt file gives may fail in torch's own checks
        config = infer_edge_config(state_dict, num_heads=num_heads, dropout=dropout)
        model = DanceDecoder(**config)
        _check_state_dict(model, state_dict, path)
        _check_finite(path, state_dict, "weights")
        model.load_state_dict(state_dict, strict=True)
        normalizer = _normalizer_from_pickle(checkpoint["normalizer"], path)
    if normalizer.num_channels != config["nfeats"]:
        raise MotionFileError(
            path, f"the normaliser has {normalizer.num_channels} channels but the model {config['nfeats']} features"
        )
    return model.eval(), normalizer


def infer_edge_config(state_dict: dict[str, torch.Tensor], num_heads: int = 8, dropout: float = 0.1) -> dict:
    """The `DanceDecoder` config of an EDGE-layout state dict (sizes from the weight shapes)."""
    shape = _shape_reader(state_dict)
    layers = {int(m.group(1)) for key in state_dict if (m := _DECODER_LAYER.match(key))}
    if not layers:
        raise ValueError("the state dict has no decoder layers: missing key `seqTransDecoder.stack.0.*`")
    latent_dim, nfeats = shape("input_projection.weight", 2)
    config = {
        "nfeats": nfeats,
        "seq_len": shape("null_cond_embed", 3)[1],
        "latent_dim": latent_dim,
        "ff_size": shape("seqTransDecoder.stack.0.linear1.weight", 2)[0],
        "num_layers": max(layers) + 1,
        "num_heads": num_heads,
        "dropout": dropout,
        "cond_feature_dim": None,
        "num_classes": None,
    }
    if "class_embedding.weight" in state_dict:
        config["num_classes"] = shape("class_embedding.weight", 2)[0]
    else:
        config["cond_feature_dim"] = shape("cond_projection.weight", 2)[1]
    return config


def save_model_with_normalizer(model: DanceDecoder, normalizer: MinMaxNormalizer | None, directory: str | Path) -> Path:
    """Save the model the diffusers way (config.json + safetensors) and the normaliser beside it."""
    directory = Path(directory)
    if normalizer is not None and normalizer.num_channels != model.config.nfeats:
        raise ValueError(
            f"`normalizer` has {normalizer.num_channels} channels, the model {model.config.nfeats} features"
        )
    model.save_pretrained(directory, safe_serialization=True)
    if normalizer is not None:
        normalizer.save_pretrained(directory)
    return directory


def load_model_with_normalizer(directory: str | Path) -> tuple[DanceDecoder, MinMaxNormalizer | None]:
    """Load what `save_model_with_normalizer` wrote: ``(model in eval mode, normaliser or None)``.

    Raises:
        FileNotFoundError: no config.json or weights.
        MotionFileError: naming the file: a config that is not a JSON object, weights or a normaliser that
            are not complete safetensors files, or hold NaN or infinite values; naming the directory: a
            config and weights that do not make a `DanceDecoder`.
    """
    directory = Path(directory)
    config_path, weights = directory / CONFIG_NAME, directory / SAFETENSORS_WEIGHTS_NAME
    with reading(config_path, "a JSON model config"):
        if not isinstance(json.loads(read_text(config_path, "model config")), dict):
            raise MotionFileError(config_path, "a model config holds a JSON object")
    stored = None
    if weights.is_file():
        with reading(weights, "a safetensors file of model weights"), safe_open(str(weights), framework="pt") as f:
            stored = set(f.keys())  # the header and the data it covers are checked on opening
    with reading(directory, f"a dpa_edge model ({CONFIG_NAME} + {SAFETENSORS_WEIGHTS_NAME})"):
        model = DanceDecoder.from_pretrained(directory)
    state = model.state_dict()
    if stored is not None and stored != set(state):  # diffusers only warns, and leaves the missing ones unset
        missing, unexpected = sorted(set(state) - stored), sorted(stored - set(state))
        raise MotionFileError(weights, f"the weights do not match the config's model: missing {missing[:5]}, "
                                       f"unexpected {[key[:60] for key in unexpected[:5]]}")  # fmt: skip
    _check_finite(weights, state, "weights")
    normalizer_path = directory / NORMALIZER_FILENAME
    if not normalizer_path.is_file():
        return model.eval(), None
    with reading(normalizer_path, "a normaliser file (safetensors)"):
        normalizer = MinMaxNormalizer.from_pretrained(directory)
    _check_finite(normalizer_path, {n: getattr(normalizer, n) for n in _NORMALIZER_STATS}, "statistics")
    return model.eval(), normalizer


_NORMALIZER_STATS = ("scale", "offset", "data_min", "data_max")


def _check_finite(path: str | Path, tensors: Mapping[str, Any], what: str) -> None:
    """Refuse NaN or infinite values in any floating tensor of `tensors`, naming the first such entry."""
    for name, value in tensors.items():
        if isinstance(value, torch.Tensor) and value.is_meta:
            raise MotionFileError(path, f"the {what} lack `{name}` (it was never loaded)")
        if isinstance(value, torch.Tensor) and value.is_floating_point() and not torch.isfinite(value).all():
            raise MotionFileError(path, f"the {what} hold NaN or infinite values (in `{name}`)")


def _read_checkpoint(path: Path) -> dict[str, Any]:
    """Unpickle an EDGE checkpoint with the weights-only unpickler and check its top-level layout."""
    if not path.is_file():
        raise FileNotFoundError(f"no EDGE checkpoint at {path}")
    if path.stat().st_size == 0:
        raise MotionFileError(path, "the file is empty (0 bytes), not a torch checkpoint")
    if not zipfile.is_zipfile(path):
        raise MotionFileError(path, "it is not a torch checkpoint file (torch.save writes a zip archive): truncated, "
                                    "or another kind of file")  # fmt: skip
    with reading(path, "a torch checkpoint"):
        try:
            with torch.serialization.safe_globals(_ALLOWED_CLASSES):
                checkpoint = torch.load(path, map_location="cpu", weights_only=True)
        except pickle.UnpicklingError as error:
            refused = re.search(r"GLOBAL ([\w.]+)", str(error))
            if refused is None:
                raise
            raise MotionFileError(
                path, f"refusing to load {path.name}: it pickles `{refused.group(1)}`, which is not part of EDGE's "
                      f"checkpoint layout (allowed: tensors, plain containers, {EDGE_NORMALIZER_CLASS}, "
                      f"{EDGE_SCALER_CLASS})"
            ) from error
    required = (*_STATE_DICT_KEYS.values(), "normalizer")
    if not isinstance(checkpoint, dict) or any(key not in checkpoint for key in required):
        found = sorted(map(str, checkpoint)) if isinstance(checkpoint, dict) else type(checkpoint).__name__
        raise MotionFileError(path, f"it is not an EDGE checkpoint: expected keys {list(required)}, got {found}")
    return checkpoint


def _shape_reader(state_dict: dict[str, torch.Tensor]) -> Callable[[str, int], tuple[int, ...]]:
    """A function returning the shape of a required state-dict entry with the given number of dims."""

    def shape(key: str, ndim: int) -> tuple[int, ...]:
        if key not in state_dict:
            raise ValueError(f"the state dict is missing key `{key}`, needed to infer the model size")
        value = state_dict[key]
        if not isinstance(value, torch.Tensor) or value.dim() != ndim:
            raise ValueError(f"state-dict entry `{key}` must be a {ndim}-d tensor, got {_describe(value)}")
        return tuple(value.shape)

    return shape


def _describe(value: object) -> str:
    """A short description of a state-dict value for error messages."""
    return f"shape {tuple(value.shape)}" if isinstance(value, torch.Tensor) else type(value).__name__


def _check_state_dict(model: DanceDecoder, state_dict: dict[str, Any], path: str | Path) -> None:
    """Name the missing, unexpected and mis-shaped keys of `state_dict` against `model`."""
    expected = model.state_dict()
    missing = [key for key in expected if key not in state_dict]
    unexpected = [key for key in state_dict if key not in expected]
    mismatched = [
        f"`{key}` {_describe(state_dict[key])}, expected {tuple(value.shape)}"
        for key, value in expected.items()
        if key in state_dict and _describe(state_dict[key]) != f"shape {tuple(value.shape)}"
    ]
    problems = []
    if missing:
        problems.append("missing keys " + ", ".join(f"`{key}`" for key in missing))
    if unexpected:
        problems.append("unexpected keys " + ", ".join(f"`{key}`" for key in unexpected))
    if mismatched:
        problems.append("wrong sizes: " + "; ".join(mismatched))
    if problems:
        raise MotionFileError(path, "the state dict does not match EDGE's DanceDecoder: " + "; ".join(problems))


def _normalizer_from_pickle(pickled: object, path: str | Path) -> MinMaxNormalizer:
    """Turn the unpickled EDGE Normalizer stand-in into a `MinMaxNormalizer`."""
    scaler = getattr(pickled, "scaler", None) if isinstance(pickled, _PickledNormalizer) else None
    if not isinstance(scaler, _PickledScaler):
        raise MotionFileError(
            path, f"`normalizer` must be a pickled {EDGE_NORMALIZER_CLASS} whose `scaler` is a "
                  f"{EDGE_SCALER_CLASS}, got {type(pickled).__name__}"
        )
    fields = vars(scaler)
    missing = [name for name in _SCALER_FIELDS if name not in fields]
    if missing:
        raise MotionFileError(path, f"the pickled {EDGE_SCALER_CLASS} lacks " + ", ".join(f"`{m}`" for m in missing))
    names = ("scale_", "min_", "data_min_", "data_max_")
    tensors = [torch.as_tensor(fields[name]).flatten() for name in names]
    _check_finite(path, dict(zip(names, tensors)), f"normaliser ({EDGE_SCALER_CLASS}) statistics")
    lo, hi = (float(v) for v in fields["feature_range"])
    return MinMaxNormalizer(*tensors, feature_range=(lo, hi), clip=bool(fields["clip"]))
