"""The embedded motion set: one compressed ``embedded.npz`` of SMPL-22 clips built from registry mocap.

The file holds plain arrays only (it loads with ``allow_pickle=False``): all clips' frames concatenated,

- ``quaternions`` (N, 22, 4) int16: unit (w, x, y, z) local joint quaternions times `QUATERNION_SCALE`
  (about 0.004 degrees of rounding), the root's global and Z-up;
- ``root_positions`` (N, 3) float32: metres, Z-up, the floor at z = 0;
- ``source_angles`` (N, 8) float16: the source skeleton's joint angles (`retarget.ANGLE_NAMES`, degrees)
  so that the retargeting can be re-checked without the sources;
- ``metadata``: a JSON string with one entry per clip (name, label, fps, source, start, frames, wrap, ...)
  and the build settings.

It is written by ``python -m dpa_edge.data.build_embedded`` (DATA_CARD.md beside it says from what).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dpa_edge.data.motion import MotionClip
from dpa_edge.model.rotations import matrix_to_quaternion, quaternion_to_matrix

__all__ = [
    "EMBEDDED_PATH",
    "QUATERNION_SCALE",
    "decode_quaternions",
    "embedded_clips",
    "embedded_metadata",
    "encode_quaternions",
    "read_embedded_arrays",
    "write_embedded",
]

EMBEDDED_PATH = Path(__file__).with_name("embedded.npz")
QUATERNION_SCALE = 32767
_ARRAYS = ("quaternions", "root_positions", "source_angles", "metadata")


def encode_quaternions(local_rotations: torch.Tensor) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> int16 quaternions (..., 4) for storage."""
    quaternions = matrix_to_quaternion(local_rotations.to(torch.float64)).numpy()
    return np.round(quaternions * QUATERNION_SCALE).astype(np.int16)


def decode_quaternions(stored: np.ndarray) -> torch.Tensor:
    """int16 quaternions (..., 4) -> float32 rotation matrices (..., 3, 3) (renormalised)."""
    return quaternion_to_matrix(torch.from_numpy(stored.astype(np.float64))).to(torch.float32)


def write_embedded(path: str | Path, arrays: dict[str, np.ndarray], metadata: dict[str, Any]) -> None:
    """Write the embedded file: `arrays` (every name of `_ARRAYS` but metadata) plus the JSON metadata."""
    missing = [name for name in _ARRAYS[:-1] if name not in arrays]
    if missing:
        raise ValueError(f"`arrays` must hold {list(_ARRAYS[:-1])}, missing {missing}")
    text = json.dumps(metadata, indent=None, sort_keys=True)
    np.savez_compressed(path, metadata=np.array(text), **{k: arrays[k] for k in _ARRAYS[:-1]})


def read_embedded_arrays(path: str | Path | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read the embedded file's arrays and its decoded metadata (no pickles)."""
    path = EMBEDDED_PATH if path is None else Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"embedded motion file not found: {path}; build it with `python -m dpa_edge.data.build_embedded`"
        )
    with np.load(path, allow_pickle=False) as data:
        missing = [name for name in _ARRAYS if name not in data.files]
        if missing:
            raise ValueError(f"{path}: missing arrays {missing}; an embedded file holds {list(_ARRAYS)}")
        arrays = {name: data[name] for name in _ARRAYS[:-1]}
        metadata = json.loads(str(data["metadata"]))
    return arrays, metadata


def embedded_metadata(path: str | Path | None = None) -> dict[str, Any]:
    """The embedded file's metadata: ``clips`` (per-clip entries) and ``build`` (settings, versions)."""
    return read_embedded_arrays(path)[1]


def embedded_clips(path: str | Path | None = None, labels: tuple[str, ...] | None = None) -> list[MotionClip]:
    """The embedded clips as `MotionClip` objects (float32 torch tensors, Z-up, 30 fps), in file order.

    Each clip covers its whole source file from its first frame (CMU's reference-pose frame excepted, see
    DATA_CARD.md). Classes: ``everyday`` (source) and the targets ``dance``, ``martial``, ``acrobatic``,
    ``floor``, ``jump``, ``climb``.

    Args:
        path: the file; defaults to the shipped ``embedded.npz``.
        labels: keep only clips of these classes; ``None`` keeps all.
    """
    arrays, metadata = read_embedded_arrays(path)
    known = sorted({c["label"] for c in metadata["clips"]})
    if labels is not None and not set(labels) <= set(known):
        raise ValueError(f"`labels` must be among {known}, got {sorted(set(labels) - set(known))}")
    clips = []
    for entry in metadata["clips"]:
        if labels is not None and entry["label"] not in labels:
            continue
        frames = slice(entry["start"], entry["start"] + entry["frames"])
        clips.append(
            MotionClip(
                name=entry["name"],
                label=entry["label"],
                fps=float(entry["fps"]),
                local_rotations=decode_quaternions(arrays["quaternions"][frames]),
                root_positions=torch.from_numpy(arrays["root_positions"][frames].astype(np.float32)),
                source=entry["source"],
                wrap=bool(entry["wrap"]),
            )
        )
    return clips
