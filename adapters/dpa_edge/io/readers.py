"""Refusing malformed files: the one error type of this adapter's file readers and the checks they share.

Every reader (motion clips, AIST++ / AMASS / HumanML3D data, BVH, model folders, EDGE checkpoints) refuses a
file it cannot use with `MotionFileError`, a ValueError whose message starts with the file's path and says
what is wrong: empty, truncated or not the expected format, a missing key (with the keys the file holds), a
wrong shape (expected and got), no frames, NaN or infinite values, counts beyond what the file holds.

- `reading` turns what a decoding library raises on a malformed file (numpy, zipfile, pickle, csv, json,
  torch, safetensors, ...) into a `MotionFileError` naming the file, so callers catch one type.
- `check_file`, `read_bytes`, `read_text` refuse a missing (FileNotFoundError), empty or oversized file.
- `read_npz` reads NumPy archives without pickle, checking each array's declared size against the bytes
  the archive really holds before anything is allocated, so a corrupt header cannot ask for unbounded memory.
- `require_keys`, `float_array`, `positive_number`, `check_duration` and `check_rotations` check what was read.

A missing file stays a FileNotFoundError (an OSError), as the standard library has it.
"""

from __future__ import annotations

import contextlib
import csv
import math
import pickle
import struct
import tokenize
import zipfile
import zlib
from collections.abc import Collection, Iterator, Sequence
from pathlib import Path

import numpy as np

__all__ = [
    "DECODE_ERRORS",
    "MAX_FILE_BYTES",
    "MAX_MOTION_SECONDS",
    "MotionFileError",
    "check_duration",
    "check_file",
    "check_rotations",
    "float_array",
    "positive_number",
    "read_bytes",
    "read_npz",
    "read_text",
    "reading",
    "require_keys",
]

MAX_FILE_BYTES = 2**30
"""The most bytes a reader loads from one file (or an archive's arrays unpack to): 1 GiB, far above any clip."""

MAX_MOTION_SECONDS = 3600.0
"""The longest motion a reader accepts (an hour): resampling a longer one to 30 fps would allocate its frames."""

_NPY_MAGIC = b"\x93NUMPY"
_MAX_QUOTED = 400  # characters of a library's message quoted in ours
_ROTATION_TOLERANCE = 1e-3

try:  # a dependency of the package; its error type is not an OSError or ValueError
    from safetensors import SafetensorError as _SafetensorError
except ImportError:  # pragma: no cover - an old safetensors without the name
    _SafetensorError = OSError

DECODE_ERRORS: tuple[type[BaseException], ...] = (
    ValueError, TypeError, KeyError, IndexError, AttributeError, EOFError, OSError, OverflowError, MemoryError,
    RecursionError, NotImplementedError, RuntimeError, SyntaxError, AssertionError, SystemError, struct.error,
    zlib.error, csv.Error, tokenize.TokenError, pickle.UnpicklingError, zipfile.BadZipFile, _SafetensorError,
)  # fmt: skip
"""What decoding a malformed file raises (json's and Unicode's errors are ValueErrors; numpy's header parser
raises tokenize's error, torch's size checks AssertionError)."""


class MotionFileError(ValueError):
    """A file that its reader cannot use: the message is ``"<path>: <problem>"``, on one line.

    Attributes:
        path: the file, as given.
        problem: what is wrong with it (line breaks of a library's message become spaces).
    """

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path, self.problem = str(path), " ".join(str(problem).split())
        super().__init__(f"{self.path}: {self.problem}")

    def __reduce__(self) -> tuple[type[MotionFileError], tuple[str, str]]:
        return type(self), (self.path, self.problem)


@contextlib.contextmanager
def reading(path: str | Path, what: str) -> Iterator[None]:
    """Turn the errors of decoding `path` (`DECODE_ERRORS`) into a `MotionFileError` saying it is not `what`.

    A `MotionFileError` passes through unchanged, and so does a FileNotFoundError (a missing file stays one).
    """
    try:
        yield
    except (MotionFileError, FileNotFoundError):
        raise
    except DECODE_ERRORS as error:
        said = str(error)
        said = said if len(said) <= _MAX_QUOTED else said[:_MAX_QUOTED] + " ..."
        raise MotionFileError(path, f"cannot be read as {what} ({type(error).__name__}: {said})") from error


def check_file(path: str | Path, kind: str = "file", max_bytes: int = MAX_FILE_BYTES) -> Path:
    """`path` as a Path, once it is known to be a non-empty file of at most `max_bytes` bytes.

    Raises:
        FileNotFoundError: ``"<kind> not found: <path>"`` when there is no such file.
        MotionFileError: for an empty file or one larger than `max_bytes`.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{kind} not found: {path}")
    size = path.stat().st_size
    if size == 0:
        raise MotionFileError(path, "the file is empty (0 bytes)")
    if size > max_bytes:
        raise MotionFileError(path, f"the file is {size} bytes, more than the {max_bytes} this reader loads")
    return path


def read_bytes(path: str | Path, kind: str = "file", max_bytes: int = MAX_FILE_BYTES) -> bytes:
    """The contents of a non-empty file of at most `max_bytes` bytes (`check_file`)."""
    path = check_file(path, kind, max_bytes)
    with reading(path, kind):
        return path.read_bytes()


def read_text(path: str | Path, kind: str = "file", max_bytes: int = MAX_FILE_BYTES) -> str:
    """The UTF-8 text of a non-empty file of at most `max_bytes` bytes; undecodable bytes become U+FFFD."""
    return read_bytes(path, kind, max_bytes).decode("utf-8", errors="replace")


def _key_names(keys: Sequence[str | tuple[str, ...]]) -> str:
    """``'a', 'b' (or 'c')`` for keys where a tuple lists alternatives."""
    names = [" (or ".join(map(repr, k)) + ")" * (len(k) - 1) if isinstance(k, tuple) else repr(k) for k in keys]
    return ", ".join(names)


def require_keys(path: str | Path, present: Collection[str], keys: Sequence[str | tuple[str, ...]],
                 what: str) -> dict[str, str]:  # fmt: skip
    """Check that every key (a tuple: one of its alternatives) is in `present`; map each key to the one found.

    Raises:
        MotionFileError: naming the first missing key, the keys `what` holds and the keys the file holds.
    """
    found = {}
    for key in keys:
        options = key if isinstance(key, tuple) else (key,)
        hit = next((option for option in options if option in present), None)
        if hit is None:
            held = ", ".join(repr(k)[:60] for k in sorted(present, key=str)[:20]) or "none"
            raise MotionFileError(path, f"missing key {_key_names([key])}; {what} holds {_key_names(keys)}, "
                                        f"this file holds {held}")  # fmt: skip
        found[options[0]] = hit
    return found


def read_npz(path: str | Path, keys: Sequence[str | tuple[str, ...]], what: str,
             optional: Sequence[str] = (), max_bytes: int = MAX_FILE_BYTES) -> dict[str, np.ndarray]:  # fmt: skip
    """The arrays `keys` (and those of `optional` it holds) of a NumPy ``.npz``, read without pickle.

    A tuple in `keys` lists alternative names; its array is returned under the name the file uses.

    Raises:
        FileNotFoundError: no such file.
        MotionFileError: the file is empty, not an ``.npz`` (text, a ``.npy``, another zip, truncated), lacks
            a key, holds object arrays, or declares more bytes than it holds or than `max_bytes`.
    """
    path = check_file(path, "npz file", max_bytes)
    with reading(path, what):
        with path.open("rb") as handle:
            head = handle.read(512)
        if head.startswith(_NPY_MAGIC):
            raise MotionFileError(path, f"a single .npy array, not an .npz archive; expected {what}")
        if not zipfile.is_zipfile(path):
            looks = "it holds text" if _is_text(head) else "truncated, or another kind of file"
            raise MotionFileError(path, f"not an .npz archive (a zip of .npy arrays): {looks}; expected {what}")
        with zipfile.ZipFile(path) as archive:
            members = {info.filename[: -len(".npy")]: info for info in archive.infolist()
                       if info.filename.endswith(".npy")}  # fmt: skip
            if not members:
                names = ", ".join(repr(n) for n in archive.namelist()[:5]) or "nothing"
                raise MotionFileError(path, f"a zip archive without .npy arrays (it holds {names}), not an .npz; "
                                            f"expected {what}")  # fmt: skip
            found = require_keys(path, members, keys, what)
            wanted = [*found.values(), *(k for k in optional if k in members and k not in found.values())]
            declared = sum(members[key].file_size for key in wanted)
            if declared > max_bytes:
                raise MotionFileError(path, f"its arrays unpack to {declared} bytes, more than the {max_bytes} "
                                            "this reader loads")  # fmt: skip
            return {key: _read_member(path, archive, key, members[key]) for key in wanted}


def _is_text(head: bytes) -> bool:
    """Whether the first bytes of a file look like text (UTF-8 without NUL or control bytes)."""
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as error:  # a multi-byte character cut at the end of `head` is still text
        if error.start < len(head) - 3:
            return False
        text = head[: error.start].decode("utf-8")
    return all(ch.isprintable() or ch in "\t\r\n" for ch in text)


def _read_member(path: Path, archive: zipfile.ZipFile, key: str, info: zipfile.ZipInfo) -> np.ndarray:
    """One ``.npy`` member, its header checked first: no objects, no more data declared than the member holds."""
    with archive.open(info) as member:
        version = np.lib.format.read_magic(member)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(member)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(member)
        else:
            raise MotionFileError(path, f"array {key!r} has an unsupported .npy format version {version}")
        if dtype.hasobject:
            raise MotionFileError(path, f"array {key!r} holds Python objects (pickled data), which are not loaded")
        declared = math.prod(shape) * dtype.itemsize
        available = info.file_size - member.tell()
        if declared > available:
            raise MotionFileError(path, f"array {key!r} declares shape {shape} of {dtype} ({declared} bytes) but "
                                        f"the file holds {available} bytes of it: truncated or corrupt")  # fmt: skip
    with archive.open(info) as member:
        return np.lib.format.read_array(member, allow_pickle=False)


def _shape_text(shape: Sequence[int | tuple[int, ...] | None]) -> str:
    """``(T, 22 or 24, 3, 3)`` for a shape pattern."""

    def dim(d: int | tuple[int, ...] | None) -> str:
        return "T" if d is None else " or ".join(map(str, d)) if isinstance(d, tuple) else str(d)

    return "(" + ", ".join(map(dim, shape)) + ("," if len(shape) == 1 else "") + ")"


def float_array(path: str | Path, name: str, value: object,
                shape: Sequence[int | tuple[int, ...] | None]) -> np.ndarray:  # fmt: skip
    """`value` (a numeric NumPy array) as float64, checked against a shape pattern, with frames, all finite.

    Args:
        path: the file it was read from, for the message.
        name: the key it was read under.
        value: what the file holds there.
        shape: one entry per dimension: a size, a tuple of allowed sizes, or None for the frame count T (> 0).

    Raises:
        MotionFileError: for something that is not a numeric array, the wrong shape (expected and got), no
            frames, or NaN or infinite values (how many, and the first frame holding one).
    """
    if not isinstance(value, np.ndarray) or value.dtype.kind not in "biuf":
        got = f"dtype {value.dtype}" if isinstance(value, np.ndarray) else type(value).__name__
        raise MotionFileError(path, f"`{name}` must be a numeric array {_shape_text(shape)}, got {got}")
    fits = value.ndim == len(shape) and all(
        d is None or (size in d if isinstance(d, tuple) else size == d) for d, size in zip(shape, value.shape)
    )
    if not fits:
        raise MotionFileError(path, f"`{name}` must be {_shape_text(shape)}, got {value.shape}")
    if value.size == 0:
        raise MotionFileError(path, f"`{name}` has 0 frames, got shape {value.shape}")
    with np.errstate(invalid="ignore", over="ignore"):  # what does not fit is NaN / inf, refused below
        array = value.astype(np.float64)
    bad = ~np.isfinite(array)
    if bad.any():
        frame = int(np.argmax(bad.reshape(len(array), -1).any(axis=1)))
        raise MotionFileError(path, f"`{name}` holds NaN or infinite values ({int(bad.sum())} of {bad.size}, the "
                                    f"first in frame {frame})")  # fmt: skip
    return array


def positive_number(path: str | Path, name: str, value: object, what: str = "number") -> float:
    """A single positive finite number (a Python number or a NumPy array of one element) as a float.

    `what` names it in the message: ``"`fps` must be a positive finite frame rate, got 0.0"``.

    Raises:
        MotionFileError: for anything else, saying what was found.
    """
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_)):
        number = float(value)
    elif isinstance(value, np.ndarray) and value.size == 1 and value.dtype.kind in "iuf":
        number = float(value.reshape(-1)[0])
    else:
        got = f"an array of shape {value.shape}, dtype {value.dtype}" if isinstance(value, np.ndarray) else repr(value)
        raise MotionFileError(path, f"`{name}` must be one positive finite {what}, got {got[:80]}")
    if not (math.isfinite(number) and number > 0):
        raise MotionFileError(path, f"`{name}` must be a positive finite {what}, got {number}")
    return number


def check_duration(path: str | Path, frames: int, seconds_per_frame: float,
                   max_seconds: float = MAX_MOTION_SECONDS) -> None:  # fmt: skip
    """Refuse a motion of `frames` frames lasting more than `max_seconds` (a frame rate or time gone wrong).

    Raises:
        MotionFileError: naming the duration, the frames and the time per frame.
    """
    duration = frames * seconds_per_frame
    if not duration <= max_seconds:
        raise MotionFileError(path, f"the motion would last {duration:.6g} s ({frames} frames of "
                                    f"{seconds_per_frame:.6g} s), more than {max_seconds:g} s: is its frame rate "
                                    "right?")  # fmt: skip


def check_rotations(path: str | Path, name: str, rotations: np.ndarray, tolerance: float = _ROTATION_TOLERANCE) -> None:
    """Refuse (..., 3, 3) matrices that are not rotations (orthonormal, determinant +1) within `tolerance`.

    Raises:
        MotionFileError: naming the first frame holding one.
    """
    with np.errstate(over="ignore", invalid="ignore"):  # huge entries give inf / NaN: refused below
        gram = np.swapaxes(rotations, -1, -2) @ rotations
        error = np.abs(gram - np.eye(3)).max(axis=(-1, -2))
        bad = ~(error <= tolerance) | ~(np.linalg.det(rotations) > 0)
    if bad.any():
        frame = int(np.argmax(bad.reshape(len(rotations), -1).any(axis=1)))
        raise MotionFileError(path, f"`{name}` are not rotation matrices (orthonormal, determinant 1; the first "
                                    f"bad one is in frame {frame})")  # fmt: skip
