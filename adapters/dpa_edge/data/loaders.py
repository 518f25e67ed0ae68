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
  offset is not added, so the root sits a constant few centimetres off the true pelvis. A folder's motion
  files are ``*_poses.npz`` (SMPL-H) and ``*_stageii.npz`` (SMPL-X); the body-shape files beside them
  (``shape.npz``, ``*_stagei.npz``) and any other npz are skipped, and counted (`find_amass_motions`).
- HumanML3D's ``index.csv`` (``source_path, start_frame, end_frame, new_name``) names subsequences of
  AMASS files; its frame numbers count at 20 fps after HumanML3D's per-dataset trims, which are applied
  here. HumanML3D itself ships joint positions, not rotations, so the rotations come from AMASS; its
  HumanAct12 rows are not in AMASS and are left out.

A malformed file (empty, truncated, not a pickle / npz / csv, a missing key, a wrong shape, no frames, NaN
or infinite values) is refused with `dpa_edge.io.readers.MotionFileError` naming the file and the problem; so is a
folder without a single motion file (the message says which files were expected and what the folder holds).
The folder loaders read motion files only and count the others they skip (`find_aist_motions`,
`find_amass_motions`); `dpa_edge.data.sources` reads whole data sets and reports those counts.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import pickle
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from dpa_edge.data.catalog import SOURCE_CLASS
from dpa_edge.data.motion import FPS, MotionClip
from dpa_edge.data.resample import frame_times_from_rate, resample
from dpa_edge.io.readers import (
    MotionFileError,
    check_duration,
    check_file,
    float_array,
    positive_number,
    read_bytes,
    read_npz,
    read_text,
    reading,
    require_keys,
)
from dpa_edge.model.rotations import axis_angle_to_matrix
from dpa_edge.model.skeleton import y_up_to_z_up

__all__ = [
    "AIST_FPS",
    "AIST_GENRES",
    "AMASS_MOTION_SUFFIXES",
    "AistFolder",
    "AmassFolder",
    "HUMANML3D_FPS",
    "HUMANML3D_TRIMS",
    "aist_root_positions",
    "find_aist_motions",
    "find_amass_motions",
    "humanml3d_clips",
    "humanml3d_index_rows",
    "load_aist",
    "load_aist_motion",
    "load_amass",
    "load_amass_motion",
    "load_humanml3d",
    "no_aist_motions",
    "no_amass_motions",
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

AMASS_MOTION_SUFFIXES = ("_poses.npz", "_stageii.npz")
"""How AMASS names its motion files: SMPL-H ``*_poses.npz``, SMPL-X ``*_stageii.npz``."""

_BODY_JOINTS = 22
_AMASS_POSE_WIDTHS = (156, 165)
_AMASS_KEYS = ("poses", "trans", ("mocap_framerate", "mocap_frame_rate"))
_AIST_KEYS = ("smpl_poses", "smpl_trans", "smpl_scaling")
_INDEX_COLUMNS = ("source_path", "start_frame", "end_frame", "new_name")
_AIST_PKL = "an AIST++ motion pkl"
_AMASS_NPZ = "an AMASS motion npz"
_log = logging.getLogger(__name__)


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


_NDARRAY = object()
"""What the unpickler gives for ``numpy.ndarray``: a token only `_ArrayUnpickler._array` accepts, not the class."""


class _ArrayUnpickler(pickle._Unpickler):
    """An unpickler that builds plain containers and numpy arrays only, none larger than the pickle itself.

    It is the pure-Python unpickler: its memo is a dict and it reads counted bytes as they come, where the C
    one sizes its memo by a (corrupt) index and allocates a (corrupt) declared length before reading. Arrays
    and scalars get a fresh dtype of the pickled one's type code and byte order, never the pickled dtype object:
    numpy's ``dtype.__setstate__`` trusts its input (corrupt flags make it treat numbers as object references,
    other corrupt states crash the interpreter), so a dtype's pickled state is read for its byte order only.
    """

    _allowed = _numpy_globals()
    _numpy = {"_reconstruct": _allowed[("numpy._core.multiarray", "_reconstruct")],
              "scalar": _allowed[("numpy._core.multiarray", "scalar")],
              "_frombuffer": _allowed[("numpy._core.numeric", "_frombuffer")]}  # fmt: skip
    dispatch = dict(pickle._Unpickler.dispatch)

    def __init__(self, data: bytes, path: Path) -> None:
        super().__init__(io.BytesIO(data), encoding="latin1")
        self._path, self._limit = path, len(data)
        self._byte_orders: dict[int, tuple[np.dtype, str]] = {}  # by id of a pickled dtype (kept alive here)

    def find_class(self, module: str, name: str) -> Any:
        found = self._allowed.get((module, name))
        if found is None:
            raise MotionFileError(self._path, f"refusing to load {module}.{name}: only plain containers and numpy "
                                              "arrays are allowed")  # fmt: skip
        stand_ins = {np.ndarray: _NDARRAY, np.dtype: self._dtype, self._numpy["_reconstruct"]: self._array,
                     self._numpy["scalar"]: self._scalar, self._numpy["_frombuffer"]: self._frombuffer}  # fmt: skip
        return stand_ins.get(found, found)

    def _dtype(self, *args: Any) -> np.dtype:
        """The pickled dtype object, refused if it holds Python objects (the arrays get `_fresh` copies of it)."""
        with warnings.catch_warnings():  # numpy warns of odd (corrupt) arguments before refusing or taking them
            warnings.simplefilter("ignore")
            dtype = np.dtype(*args)
        self._fresh(dtype)
        return dtype

    def _fresh(self, dtype: Any) -> np.dtype:
        """A new dtype of `dtype`'s type code; refused if it holds Python objects (what pickle runs code through)."""
        dtype = np.dtype(dtype)
        if dtype.hasobject:
            raise MotionFileError(self._path, "refusing to load an object array: only numeric and text arrays")
        fresh = np.dtype(dtype.str)
        _, order = self._byte_orders.get(id(dtype), (dtype, "|"))
        return fresh.newbyteorder(order) if order in "<>" else fresh

    def _array(self, subtype: Any, shape: Any, dtype: Any) -> np.ndarray:
        """The array constructor of numpy, for a plain ndarray no larger than the whole pickle (else: corrupt)."""
        if subtype is not _NDARRAY:
            raise MotionFileError(self._path, "a pickled array is not a plain numpy.ndarray")
        dims = tuple(shape) if isinstance(shape, (tuple, list)) else (shape,)
        if not all(isinstance(d, int) and d >= 0 for d in dims):
            raise MotionFileError(self._path, f"a pickled array has an invalid shape {str(dims)[:80]}")
        dtype = self._fresh(dtype)
        size = math.prod(dims) * dtype.itemsize
        if size > self._limit:
            raise MotionFileError(self._path, f"a pickled array claims {size} bytes, more than the whole file "
                                              f"({self._limit} bytes)")  # fmt: skip
        return self._numpy["_reconstruct"](np.ndarray, shape, dtype)

    def _scalar(self, dtype: Any, *args: Any) -> Any:
        """A numpy scalar, of a fresh dtype."""
        return self._numpy["scalar"](self._fresh(dtype), *args)

    def _frombuffer(self, buffer: Any, dtype: Any, *args: Any) -> np.ndarray:
        """An array over pickled bytes (protocol 5), of a fresh dtype."""
        return self._numpy["_frombuffer"](buffer, self._fresh(dtype), *args)

    def load_build(self) -> None:
        """BUILD: a dtype's state gives its byte order only; an array's state gets a fresh dtype."""
        inst, state = self.stack[-2], self.stack[-1]
        if isinstance(inst, np.dtype):
            if not (isinstance(state, tuple) and len(state) > 1 and state[1] in ("<", ">", "|", "=")):
                raise MotionFileError(self._path, "a pickled dtype has an invalid state")
            self._byte_orders[id(inst)] = (inst, state[1])
            self.stack.pop()
            return
        if isinstance(inst, np.ndarray):
            if not (isinstance(state, tuple) and len(state) == 5):
                raise MotionFileError(self._path, "a pickled array has an invalid state")
            self.stack[-1] = (*state[:2], self._fresh(state[2]), *state[3:])
        super().load_build()

    dispatch[pickle.BUILD[0]] = load_build


def safe_load_pickle(path: str | Path) -> Any:
    """Unpickle a file of plain containers and numpy arrays, refusing any other class (no code runs).

    Raises:
        FileNotFoundError: no such file.
        MotionFileError: an empty, truncated or corrupt pickle, or one that pickles anything else.
    """
    path = Path(path)
    data = read_bytes(path, "pickle file")
    with reading(path, "a pickle of plain containers and numpy arrays"):
        return _ArrayUnpickler(data, path).load()


def _to_clip(
    poses: np.ndarray, trans: np.ndarray, fps: float, name: str, label: str, source: str, y_up: bool
) -> MotionClip:
    """A 30 fps Z-up MotionClip from (T, 22 * 3) axis-angle poses and (T, 3) root positions at `fps`."""
    frames = poses.shape[0]
    if frames == 0 or trans.shape != (frames, 3):
        raise MotionFileError(source, f"poses {poses.shape} and translations {trans.shape} must share T > 0 frames")
    check_duration(source, frames, 1.0 / fps)
    rotations = axis_angle_to_matrix(torch.from_numpy(poses.reshape(frames, _BODY_JOINTS, 3).astype(np.float64)))
    root = torch.from_numpy(trans.astype(np.float64))
    rotations, root = resample(frame_times_from_rate(frames, fps, f"frame rate of {source}"), rotations, root, FPS)
    if y_up:
        rotations, root = y_up_to_z_up(rotations, root)
    rotations, root = rotations.float(), root.float()
    if not (torch.isfinite(rotations).all() and torch.isfinite(root).all()):
        raise MotionFileError(source, "its poses or translations are too large to be rotations and positions "
                                      "(not finite once converted)")  # fmt: skip
    return MotionClip(name, label, float(FPS), rotations, root, source)


def aist_root_positions(data: dict, path: str | Path) -> np.ndarray:
    """AIST++'s root positions ``smpl_trans / smpl_scaling`` (T, 3), Y-up, as EDGE reads them.

    Raises:
        MotionFileError: for a missing key, a `smpl_trans` that is not (T, 3) finite numbers, or a
            `smpl_scaling` that is not one positive number.
    """
    require_keys(path, data, ("smpl_trans", "smpl_scaling"), _AIST_PKL)
    scaling = positive_number(path, "smpl_scaling", data["smpl_scaling"])
    return float_array(path, "smpl_trans", data["smpl_trans"], (None, 3)) / scaling


def load_aist_motion(path: str | Path, fps: float = AIST_FPS) -> MotionClip:
    """One AIST++ motion pkl as a 30 fps SMPL-22 clip labelled with its genre (`AIST_GENRES`)."""
    path = Path(path)
    code = path.name.split("_", 1)[0]
    if code not in AIST_GENRES:
        raise MotionFileError(path, f"the file name must start with a genre code {sorted(AIST_GENRES)}, got {code!r}")
    data = safe_load_pickle(path)
    if not isinstance(data, dict):
        raise MotionFileError(path, f"an AIST++ motion pkl holds a dict, got {type(data).__name__}")
    require_keys(path, data, _AIST_KEYS, _AIST_PKL)
    poses = float_array(path, "smpl_poses", data["smpl_poses"], (None, 72))
    trans = aist_root_positions(data, path)
    body = poses[:, : 3 * _BODY_JOINTS]
    return _to_clip(body, trans, fps, path.stem, AIST_GENRES[code], str(path), y_up=True)


class AistFolder(NamedTuple):
    """The files of an AIST++ motions folder: its motion pkl files and the others, both sorted."""

    motions: list[Path]
    skipped: list[Path]


def _is_aist_motion(path: Path) -> bool:
    return path.suffix == ".pkl" and path.name.split("_", 1)[0] in AIST_GENRES


def find_aist_motions(folder: str | Path) -> AistFolder:
    """The motion files of an AIST++ motions folder (``*.pkl`` named by a genre code) and the files skipped.

    AIST++ keeps its motions in one flat folder (``motions/``); any other file there (a pkl not named by a genre
    code, a text file) is `AistFolder.skipped`. Subfolders are not searched.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"AIST++ motion folder not found: {folder}")
    motions, skipped = [], []
    for path in sorted(p for p in folder.iterdir() if p.is_file()):
        (motions if _is_aist_motion(path) else skipped).append(path)
    return AistFolder(motions, skipped)


def no_aist_motions(folder: str | Path, found: AistFolder) -> MotionFileError:
    """The error for an AIST++ folder without motion files: what was expected and what is there instead."""
    folder = Path(folder)
    hint = f"; it has a motions/ subfolder: pass {folder / 'motions'}" if (folder / "motions").is_dir() else ""
    others = f"{len(found.skipped)} other files ({_some(found.skipped)})" if found.skipped else "no files"
    return MotionFileError(folder, f"holds no AIST++ motion files: expected *.pkl files named by a genre code "
                                   f"{sorted(AIST_GENRES)} such as gBR_sBM_cAll_d04_mBR0_ch01.pkl (the motions/ "
                                   f"folder of AIST++), found {others}{hint}")  # fmt: skip


def _some(paths: list[Path], count: int = 3) -> str:
    names = ", ".join(p.name for p in paths[:count])
    return names + (f", ... {len(paths) - count} more" if len(paths) > count else "")


def load_aist(folder: str | Path, fps: float = AIST_FPS) -> list[MotionClip]:
    """Every motion pkl of an AIST++ motions folder (`find_aist_motions`), sorted by name.

    Other files are skipped; how many is logged (a warning of this module's logger).

    Raises:
        FileNotFoundError: no such folder.
        MotionFileError: the folder holds no motion file (the message says what was expected), or a motion
            file is malformed.
    """
    folder = Path(folder)
    found = find_aist_motions(folder)
    if not found.motions:
        raise no_aist_motions(folder, found)
    if found.skipped:
        _log.warning("%s: read %d AIST++ motion files, skipped %d other files (%s)", folder, len(found.motions),
                     len(found.skipped), _some(found.skipped))  # fmt: skip
    return [load_aist_motion(p, fps) for p in found.motions]


def _amass_arrays(path: Path) -> tuple[np.ndarray, np.ndarray, float]:
    """(T, 66) body poses, (T, 3) translations and the frame rate of an AMASS npz."""
    check_file(path, "AMASS file")
    arrays = read_npz(path, _AMASS_KEYS, _AMASS_NPZ)
    rate_key = "mocap_framerate" if "mocap_framerate" in arrays else "mocap_frame_rate"
    fps = positive_number(path, rate_key, arrays[rate_key], "frame rate")
    poses = float_array(path, "poses", arrays["poses"], (None, _AMASS_POSE_WIDTHS))
    trans = float_array(path, "trans", arrays["trans"], (len(poses), 3))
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


class AmassFolder(NamedTuple):
    """The npz files under an AMASS folder: its motions and the others (body shapes), both sorted."""

    motions: list[Path]
    skipped: list[Path]


def find_amass_motions(folder: str | Path) -> AmassFolder:
    """The motion files under an AMASS folder (`AMASS_MOTION_SUFFIXES`, recursively) and the npz files skipped.

    AMASS keeps each subject's body shape beside its motions (SMPL-H ``shape.npz``, SMPL-X ``*_stagei.npz``):
    those, like any npz not named as a motion, are `AmassFolder.skipped`.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"AMASS folder not found: {folder}")
    motions, skipped = [], []
    for path in sorted(folder.rglob("*.npz")):
        (motions if path.name.endswith(AMASS_MOTION_SUFFIXES) else skipped).append(path)
    return AmassFolder(motions, skipped)


def no_amass_motions(folder: str | Path, found: AmassFolder) -> MotionFileError:
    """The error for an AMASS folder without motion files: what was expected and what is there instead."""
    others = f"{len(found.skipped)} other npz files ({_some(found.skipped)})" if found.skipped else "no npz files"
    return MotionFileError(folder, "holds no AMASS motion files: expected " + " or ".join(
        f"*{s}" for s in AMASS_MOTION_SUFFIXES) + f" (SMPL-H, SMPL-X) in it or its subfolders, found {others}")


def load_amass(folder: str | Path, label: str = SOURCE_CLASS) -> list[MotionClip]:
    """Every motion file under an AMASS folder (`find_amass_motions`, sorted) as clips of one class.

    The other npz files (body shapes) are skipped; how many is logged (a warning of this module's logger)
    and is ``len(find_amass_motions(folder).skipped)``.

    Raises:
        FileNotFoundError: no such folder.
        MotionFileError: the folder holds no motion file (the message says what was expected), or a motion
            file is malformed.
    """
    folder = Path(folder)
    motions, skipped = find_amass_motions(folder)
    if not motions:
        raise no_amass_motions(folder, AmassFolder(motions, skipped))
    if skipped:
        _log.warning("%s: read %d AMASS motion files (%s), skipped %d other npz files (body shapes such as "
                     "shape.npz or *_stagei.npz)", folder, len(motions), " / ".join(f"*{s}" for s in
                     AMASS_MOTION_SUFFIXES), len(skipped))  # fmt: skip
    return [load_amass_motion(p, label, name=str(p.relative_to(folder).with_suffix(""))) for p in motions]


def read_humanml3d_index(path: str | Path) -> list[dict[str, Any]]:
    """HumanML3D's index.csv rows (``source_path, start_frame, end_frame, new_name``), HumanAct12 left out."""
    return humanml3d_index_rows(path)[0]


def humanml3d_index_rows(path: str | Path) -> tuple[list[dict[str, Any]], int]:
    """HumanML3D's index.csv rows from AMASS (as `read_humanml3d_index`) and how many HumanAct12 rows were left out."""
    path = Path(path)
    left_out = 0
    text = read_text(path, "HumanML3D index")
    rows = []
    with reading(path, "HumanML3D's index.csv"):
        reader = csv.DictReader(io.StringIO(text.removeprefix("\ufeff"), newline=""))  # a BOM is not a column
        fields = reader.fieldnames or []
        missing = [c for c in _INDEX_COLUMNS if c not in fields]
        if missing:
            raise MotionFileError(path, f"missing column {missing[0]!r}; the index has {list(_INDEX_COLUMNS)}, "
                                        f"this file has {[f[:40] for f in fields[:8]]}")  # fmt: skip
        for row in reader:
            if None in row or None in row.values():
                raise MotionFileError(path, f"line {reader.line_num} does not have the header's {len(fields)} "
                                            "columns")  # fmt: skip
            if "humanact12" in row["source_path"]:
                left_out += 1
                continue
            try:
                row["start_frame"], row["end_frame"] = int(row["start_frame"]), int(row["end_frame"])
            except ValueError:
                raise MotionFileError(path, f"line {reader.line_num}: start_frame and end_frame must be whole "
                                            f"numbers, got {row['start_frame'][:20]!r} and "
                                            f"{row['end_frame'][:20]!r}") from None  # fmt: skip
            rows.append(row)
    return rows, left_out


def _amass_file(source_path: str, amass_root: Path) -> Path:
    """Map HumanML3D's ``./pose_data/<subset>/.../<name>.npy`` to ``<amass_root>/<subset>/.../<name>.npz``."""
    relative = source_path.replace("\\", "/").split("pose_data/", 1)[-1]
    return amass_root / Path(relative).with_suffix(".npz")


def load_humanml3d(index_path: str | Path, amass_root: str | Path, label: str = SOURCE_CLASS) -> list[MotionClip]:
    """HumanML3D's AMASS subsequences (its index.csv) as 30 fps SMPL-22 clips named by ``new_name``.

    A row's frames count at 20 fps after the subset's trim (`HUMANML3D_TRIMS`); HumanML3D downsamples
    AMASS by ``int(mocap_framerate / 20)``, so source frame = (trim frames + row frame) * that step.
    """
    return humanml3d_clips(read_humanml3d_index(index_path), index_path, amass_root, label)


def humanml3d_clips(rows: list[dict[str, Any]], index_path: str | Path, amass_root: str | Path,
                    label: str = SOURCE_CLASS) -> list[MotionClip]:
    """The clips of index rows already read (`humanml3d_index_rows`) from `index_path`, as `load_humanml3d`."""
    amass_root = Path(amass_root)
    clips, loaded = [], {}
    for row in rows:
        path = _amass_file(row["source_path"], amass_root)
        if path not in loaded:
            if not path.is_file():
                raise FileNotFoundError(f"{index_path}: row {row['new_name']!r} names {row['source_path']!r}, but "
                                        f"{path} does not exist: the AMASS folder must be the one its source_path "
                                        "column points into (pose_data/<subset>/...)")  # fmt: skip
            loaded[path] = _amass_arrays(path)
        poses, trans, fps = loaded[path]
        step = int(fps / HUMANML3D_FPS)
        if step < 1:
            raise MotionFileError(path, f"frame rate {fps} is below HumanML3D's {HUMANML3D_FPS} fps")
        trim = next((int(s * HUMANML3D_FPS) for k, s in HUMANML3D_TRIMS.items() if k in row["source_path"]), 0)
        start, stop = (trim + row["start_frame"]) * step, min((trim + row["end_frame"]) * step, poses.shape[0])
        if not 0 <= start < stop:
            raise MotionFileError(index_path, f"row {row['new_name']!r} selects no frames of {path} ({start}:{stop} "
                                              f"of {poses.shape[0]})")  # fmt: skip
        name = Path(row["new_name"]).stem
        clips.append(
            _to_clip(poses[start:stop], trans[start:stop], fps, name, label, f"{path} [{start}:{stop}]", y_up=False)
        )
    return clips
