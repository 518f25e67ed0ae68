"""Loaders for the paper's real data sets: AIST++ (10 dance genres) and AMASS with HumanML3D's index.

None of them ships here; point these at your own copies. Every loader returns `MotionClip` objects on
SMPL-22 at 30 fps, Z-up (as the EDGE adapter uses):

- AIST++ motion pkl files hold ``smpl_poses`` (T, 72) axis-angle, ``smpl_trans`` (T, 3) and
  ``smpl_scaling``, Y-up at 60 fps; the root is ``smpl_trans / smpl_scaling`` (as EDGE), the genre comes
  from the file name (``gBR_sBM_cAll_d04_mBR0_ch01.pkl`` is break). A pkl is read by a restricted
  unpickler that builds only plain containers and numpy arrays and refuses anything else.
- AMASS npz files hold ``poses`` (T, 156) for SMPL-H or (T, 165) for SMPL-X, whose first 66 columns are
  the 22 body joints, ``trans`` (T, 3) and ``mocap_framerate`` (or ``mocap_frame_rate``); they are Z-up
  already. As for AIST++ (and EDGE), the root is the translation: SMPL's shape-dependent rest pelvis
  offset is not added, so the root sits a constant few centimetres off the true pelvis.
- HumanML3D's ``index.csv`` (``source_path, start_frame, end_frame, new_name``) names subsequences of
  AMASS files; its frame numbers count at 20 fps after HumanML3D's per-dataset trims, which are applied
  here. HumanML3D itself ships joint positions, not rotations, so the rotations come from AMASS; its
  HumanAct12 rows are not in AMASS and are left out.
"""

from __future__ import annotations

import csv
import io
import pickle
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dpa_edge.data.catalog import SOURCE_CLASS
from dpa_edge.data.motion import FPS, MotionClip
from dpa_edge.data.resample import frame_times_from_rate, resample
from dpa_edge.rotations import axis_angle_to_matrix
from dpa_edge.skeleton import y_up_to_z_up

__all__ = [
    "AIST_FPS",
    "AIST_GENRES",
    "HUMANML3D_FPS",
    "HUMANML3D_TRIMS",
    "aist_root_positions",
    "load_aist",
    "load_aist_motion",
    "load_amass",
    "load_amass_motion",
    "load_humanml3d",
    "read_humanml3d_index",
    "safe_load_pickle",
]

AIST_FPS = 60
AIST_GENRES = {
    "gBR": "break", "gPO": "pop", "gLO": "lock", "gMH": "middle_hiphop", "gLH": "la_hiphop",
    "gHO": "house", "gWA": "waack", "gKR": "krump", "gJS": "street_jazz", "gJB": "ballet_jazz",
}  # fmt: skip
"""AIST++'s genre codes (the file names' first field) and the class names used here."""

HUMANML3D_FPS = 20
HUMANML3D_TRIMS = {
    "Eyes_Japan_Dataset": 3.0, "MPI_HDM05": 3.0, "TotalCapture": 1.0, "MPI_Limits": 1.0, "Transitions_mocap": 0.5,
}  # fmt: skip
"""Seconds HumanML3D drops from the start of these AMASS subsets before its frame numbers count."""

_BODY_JOINTS = 22
_AMASS_POSE_WIDTHS = (156, 165)
_INDEX_COLUMNS = ("source_path", "start_frame", "end_frame", "new_name")


def _numpy_globals() -> dict[tuple[str, str], Callable[..., Any]]:
    """The only globals a numpy-array pickle needs, under the module names numpy 1 and 2 write."""
    reconstruct = np.array(0).__reduce__()[0]
    scalar = np.float64(0).__reduce__()[0]
    frombuffer = np.arange(1).__reduce_ex__(5)[0]  # protocol-5 pickles of numpy >= 2 arrays (our own write_pkl)
    allowed = {}
    for module in ("numpy.core.multiarray", "numpy._core.multiarray"):
        allowed[(module, "_reconstruct")] = reconstruct
        allowed[(module, "scalar")] = scalar
    for module in ("numpy.core.numeric", "numpy._core.numeric"):
        allowed[(module, "_frombuffer")] = frombuffer
    allowed[("numpy", "ndarray")] = np.ndarray
    allowed[("numpy", "dtype")] = np.dtype
    return allowed


class _ArrayUnpickler(pickle.Unpickler):
    """An unpickler that builds plain containers and numpy arrays only."""

    _allowed = _numpy_globals()

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in self._allowed:
            return self._allowed[(module, name)]
        raise pickle.UnpicklingError(
            f"refusing to load {module}.{name}: only plain containers and numpy arrays are allowed"
        )


def safe_load_pickle(path: str | Path) -> Any:
    """Unpickle a file of plain containers and numpy arrays, refusing any other class (no code runs)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pickle file not found: {path}")
    try:
        return _ArrayUnpickler(io.BytesIO(path.read_bytes()), encoding="latin1").load()
    except pickle.UnpicklingError as error:
        raise ValueError(f"{path}: {error}") from None


def _require(present: Iterable[str], keys: tuple[str, ...], path: Path, what: str) -> None:
    """Raise a ValueError naming the first of `keys` missing from `present`."""
    present = set(present)
    missing = [k for k in keys if k not in present]
    if missing:
        raise ValueError(f"{path}: missing key {missing[0]!r}; {what} holds {list(keys)}")


def _to_clip(
    poses: np.ndarray, trans: np.ndarray, fps: float, name: str, label: str, source: str, y_up: bool
) -> MotionClip:
    """A 30 fps Z-up MotionClip from (T, 22 * 3) axis-angle poses and (T, 3) root positions at `fps`."""
    frames = poses.shape[0]
    if frames == 0 or trans.shape != (frames, 3):
        raise ValueError(f"{source}: poses {poses.shape} and translations {trans.shape} must share T > 0 frames")
    rotations = axis_angle_to_matrix(torch.from_numpy(poses.reshape(frames, _BODY_JOINTS, 3).astype(np.float64)))
    root = torch.from_numpy(trans.astype(np.float64))
    rotations, root = resample(frame_times_from_rate(frames, fps, f"frame rate of {source}"), rotations, root, FPS)
    if y_up:
        rotations, root = y_up_to_z_up(rotations, root)
    return MotionClip(name, label, float(FPS), rotations.float(), root.float(), source)


def aist_root_positions(data: dict, path: str | Path) -> np.ndarray:
    """AIST++'s root positions ``smpl_trans / smpl_scaling`` (T, 3), Y-up, as EDGE reads them."""
    scaling = float(np.asarray(data["smpl_scaling"], dtype=np.float64).reshape(-1)[0])
    if not np.isfinite(scaling) or scaling <= 0:
        raise ValueError(f"{path}: `smpl_scaling` must be positive, got {scaling}")
    return np.asarray(data["smpl_trans"], dtype=np.float64) / scaling


def load_aist_motion(path: str | Path, fps: float = AIST_FPS) -> MotionClip:
    """One AIST++ motion pkl as a 30 fps SMPL-22 clip labelled with its genre (`AIST_GENRES`)."""
    path = Path(path)
    code = path.name.split("_", 1)[0]
    if code not in AIST_GENRES:
        raise ValueError(f"{path}: the file name must start with a genre code {sorted(AIST_GENRES)}, got {code!r}")
    data = safe_load_pickle(path)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: an AIST++ motion pkl holds a dict, got {type(data).__name__}")
    _require(data.keys(), ("smpl_poses", "smpl_trans", "smpl_scaling"), path, "an AIST++ motion pkl")
    poses = np.asarray(data["smpl_poses"], dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 72:
        raise ValueError(f"{path}: `smpl_poses` must be (T, 72), got {poses.shape}")
    trans = aist_root_positions(data, path)
    body = poses[:, : 3 * _BODY_JOINTS]
    return _to_clip(body, trans, fps, path.stem, AIST_GENRES[code], str(path), y_up=True)


def load_aist(folder: str | Path, fps: float = AIST_FPS) -> list[MotionClip]:
    """Every ``*.pkl`` in an AIST++ motions folder, sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"AIST++ motion folder not found: {folder}")
    return [load_aist_motion(p, fps) for p in sorted(folder.glob("*.pkl"))]


def _amass_arrays(path: Path) -> tuple[np.ndarray, np.ndarray, float]:
    """(T, 66) body poses, (T, 3) translations and the frame rate of an AMASS npz."""
    if not path.is_file():
        raise FileNotFoundError(f"AMASS file not found: {path}")
    with np.load(path, allow_pickle=False) as data:
        _require(data.files, ("poses", "trans"), path, "an AMASS npz")
        rate_key = next((k for k in ("mocap_framerate", "mocap_frame_rate") if k in data.files), None)
        if rate_key is None:
            raise ValueError(f"{path}: missing key 'mocap_framerate' (or 'mocap_frame_rate')")
        poses, trans, fps = data["poses"], data["trans"], float(data[rate_key])
    if poses.ndim != 2 or poses.shape[1] not in _AMASS_POSE_WIDTHS:
        raise ValueError(f"{path}: `poses` must be (T, 156) or (T, 165), got {poses.shape}")
    return poses[:, : 3 * _BODY_JOINTS], trans, fps


def load_amass_motion(
    path: str | Path, label: str = SOURCE_CLASS, start: int = 0, stop: int | None = None, name: str | None = None
) -> MotionClip:
    """One AMASS npz (or its source frames ``start:stop``) as a 30 fps SMPL-22 clip, one aggregated class."""
    path = Path(path)
    poses, trans, fps = _amass_arrays(path)
    stop = poses.shape[0] if stop is None else stop
    if not 0 <= start < stop <= poses.shape[0]:
        raise ValueError(f"{path}: frames {start}:{stop} must lie within its {poses.shape[0]} frames")
    return _to_clip(poses[start:stop], trans[start:stop], fps, name or path.stem, label, str(path), y_up=False)


def load_amass(folder: str | Path, label: str = SOURCE_CLASS) -> list[MotionClip]:
    """Every ``*.npz`` under an AMASS folder (recursively, sorted) as clips of one class."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"AMASS folder not found: {folder}")
    return [
        load_amass_motion(p, label, name=str(p.relative_to(folder).with_suffix("")))
        for p in sorted(folder.rglob("*.npz"))
    ]


def read_humanml3d_index(path: str | Path) -> list[dict[str, Any]]:
    """HumanML3D's index.csv rows (``source_path, start_frame, end_frame, new_name``), HumanAct12 left out."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"HumanML3D index not found: {path}")
    with path.open(newline="") as handle:
        reader = csv.DictReader(handle)
        missing = [c for c in _INDEX_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"{path}: missing column {missing[0]!r}; the index has {list(_INDEX_COLUMNS)}")
        rows = [row for row in reader if "humanact12" not in row["source_path"]]
    for row in rows:
        row["start_frame"], row["end_frame"] = int(row["start_frame"]), int(row["end_frame"])
    return rows


def _amass_file(source_path: str, amass_root: Path) -> Path:
    """Map HumanML3D's ``./pose_data/<subset>/.../<name>.npy`` to ``<amass_root>/<subset>/.../<name>.npz``."""
    relative = source_path.replace("\\", "/").split("pose_data/", 1)[-1]
    return amass_root / Path(relative).with_suffix(".npz")


def load_humanml3d(index_path: str | Path, amass_root: str | Path, label: str = SOURCE_CLASS) -> list[MotionClip]:
    """HumanML3D's AMASS subsequences (its index.csv) as 30 fps SMPL-22 clips named by ``new_name``.

    A row's frames count at 20 fps after the subset's trim (`HUMANML3D_TRIMS`); HumanML3D downsamples
    AMASS by ``int(mocap_framerate / 20)``, so source frame = (trim frames + row frame) * that step.
    """
    amass_root = Path(amass_root)
    clips, loaded = [], {}
    for row in read_humanml3d_index(index_path):
        path = _amass_file(row["source_path"], amass_root)
        if path not in loaded:
            loaded[path] = _amass_arrays(path)
        poses, trans, fps = loaded[path]
        step = int(fps / HUMANML3D_FPS)
        if step < 1:
            raise ValueError(f"{path}: frame rate {fps} is below HumanML3D's {HUMANML3D_FPS} fps")
        trim = next((int(s * HUMANML3D_FPS) for k, s in HUMANML3D_TRIMS.items() if k in row["source_path"]), 0)
        start, stop = (trim + row["start_frame"]) * step, min((trim + row["end_frame"]) * step, poses.shape[0])
        if not 0 <= start < stop:
            raise ValueError(f"{path}: row {row['new_name']!r} selects no frames ({start}:{stop} of {poses.shape[0]})")
        name = Path(row["new_name"]).stem
        clips.append(
            _to_clip(poses[start:stop], trans[start:stop], fps, name, label, f"{path} [{start}:{stop}]", y_up=False)
        )
    return clips
