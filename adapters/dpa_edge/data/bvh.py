"""A BVH (Biovision hierarchy) reader: skeleton, per-joint channel orders, frames and frame time.

Conventions read from the format: each joint's local transform is ``T(offset) R``, with ``R`` the product
of its rotation channels in the listed order (``Zrotation Xrotation Yrotation`` gives ``Rz @ Rx @ Ry``),
angles in degrees; position channels replace the joint's offset (exporters put the first frame's root
position in the root OFFSET, so adding both would double it). End Sites become channel-less joints named
``<parent>_End``. BVH carries no unit: `unit_scale` gives metres per file unit (centimetres: 0.01).

A malformed file is refused with `dpa_edge.io.readers.MotionFileError` naming the file (or `origin`) and the
problem: no HIERARCHY / MOTION, a block that ends early, unknown channels, joints nested deeper than
`MAX_DEPTH`, a 'Frames:' count that the lines do not hold, no frames, non-numbers, NaN or infinite values.
Memory follows the lines the file holds, never a count it declares.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch

from dpa_edge.data.motion import SourceMotion
from dpa_edge.io.readers import MotionFileError, check_duration, read_text, reading
from dpa_edge.model.rotations import axis_angle_to_matrix
from dpa_edge.model.skeleton import Skeleton

__all__ = ["MAX_DEPTH", "parse_bvh", "read_bvh"]

MAX_DEPTH = 256
"""The deepest joint nesting read (SMPL's is 8, CMU's 9): deeper is a corrupt file, not a skeleton."""

_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
_CHANNELS = {f"{axis}{kind}" for axis in "xyz" for kind in ("position", "rotation")}


@dataclass
class _Joint:
    name: str
    parent: int
    offset: tuple[float, float, float]
    channels: tuple[str, ...]


class _Tokens:
    """Whitespace tokens of the HIERARCHY section with a cursor and error messages that name the source."""

    def __init__(self, words: list[str], origin: str) -> None:
        self.words, self.pos, self.origin = words, 0, origin

    def next(self) -> str:
        if self.pos >= len(self.words):
            raise MotionFileError(self.origin, "the HIERARCHY section ends early")
        self.pos += 1
        return self.words[self.pos - 1]

    def expect(self, word: str) -> None:
        got = self.next()
        if got.upper() != word.upper():
            raise MotionFileError(self.origin, f"expected {word!r} in the HIERARCHY section, got {got[:40]!r}")

    def floats(self, count: int) -> tuple[float, ...]:
        words = [self.next() for _ in range(count)]
        try:
            values = tuple(float(w) for w in words)
        except ValueError:
            values = ()
        if not all(math.isfinite(v) for v in values) or len(values) != count:
            raise MotionFileError(self.origin, f"expected {count} finite numbers, got {[w[:20] for w in words]}")
        return values


def _parse_joint(tokens: _Tokens, name: str, parent: int, joints: list[_Joint], depth: int = 0) -> None:
    """Parse one ``{ OFFSET CHANNELS children }`` block into `joints` (depth first, parents first)."""
    if depth > MAX_DEPTH:
        raise MotionFileError(tokens.origin, f"joints nested deeper than {MAX_DEPTH} levels: not a skeleton")
    tokens.expect("{")
    tokens.expect("OFFSET")
    offset = tokens.floats(3)
    tokens.expect("CHANNELS")
    count_word = tokens.next()
    if not count_word.isdigit():
        raise MotionFileError(tokens.origin, f"joint {name!r} has a non-integer channel count {count_word[:20]!r}")
    channels = tuple(tokens.next().lower() for _ in range(int(count_word)))
    unknown = [c for c in channels if c not in _CHANNELS]
    if unknown:
        raise MotionFileError(tokens.origin, f"joint {name!r} has unknown channels {unknown[:6]}; allowed "
                                             f"{sorted(_CHANNELS)}")  # fmt: skip
    index = len(joints)
    joints.append(_Joint(name, parent, offset, channels))
    while True:
        word = tokens.next()
        if word == "}":
            return
        if word.upper() == "JOINT":
            _parse_joint(tokens, tokens.next(), index, joints, depth + 1)
        elif word.upper() == "END":
            tokens.expect("Site")
            tokens.expect("{")
            tokens.expect("OFFSET")
            joints.append(_Joint(f"{name}_End", index, tokens.floats(3), ()))
            tokens.expect("}")
        else:
            raise MotionFileError(tokens.origin, f"unexpected {word[:40]!r} inside joint {name!r}")


def _header_number(line: str, origin: str, kind: type[int] | type[float]) -> int | float:
    """The number after the colon of a 'Frames:' or 'Frame Time:' line."""
    label, _, text = line.partition(":")
    try:
        return kind(text.strip())
    except ValueError:
        what = "a whole number" if kind is int else "a number"
        got = text.strip()[:40]
        raise MotionFileError(origin, f"'{label.strip()}:' must be followed by {what}, got {got!r}") from None


def _parse_motion(lines: list[str], num_channels: int, origin: str) -> tuple[torch.Tensor, float]:
    """Parse the MOTION section: (frames, channels) values and the frame time in seconds."""
    if len(lines) < 3 or not lines[1].lower().startswith("frames:") or not lines[2].lower().startswith("frame time:"):
        raise MotionFileError(origin, "the MOTION section must start with 'Frames:' and 'Frame Time:' lines")
    declared = _header_number(lines[1], origin, int)
    frame_time = _header_number(lines[2], origin, float)
    if declared < 0:
        raise MotionFileError(origin, f"'Frames: {declared}' must not be negative")
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise MotionFileError(origin, f"'Frame Time' must be a positive number of seconds, got {frame_time}")
    rows = [line.split() for line in lines[3:] if line.strip()]  # what the file holds, whatever it declares
    bad = [i for i, row in enumerate(rows) if len(row) != num_channels]
    if bad:
        raise MotionFileError(
            origin, f"frame {bad[0]} has {len(rows[bad[0]])} values, the hierarchy declares {num_channels} channels"
        )
    # Some exporters declare one frame less than they write (Boxing_Toes.bvh: 3069 declared, 3070 written);
    # every complete frame is kept, a file shorter than declared is truncated and refused.
    if len(rows) < declared:
        raise MotionFileError(origin, f"'Frames: {declared}' declared but only {len(rows)} frame lines found")
    if not rows:
        raise MotionFileError(origin, "the MOTION section has no frames")
    check_duration(origin, len(rows), frame_time)
    try:
        values = torch.tensor([[float(v) for v in row] for row in rows], dtype=torch.float64)
    except ValueError:
        frame = next(i for i, row in enumerate(rows) if not all(_is_number(v) for v in row))
        word = next(v for v in rows[frame] if not _is_number(v))
        raise MotionFileError(origin, f"frame {frame} holds {word[:20]!r}, not a number") from None
    if not torch.isfinite(values).all():
        frame = int(torch.nonzero(~torch.isfinite(values).all(dim=1))[0, 0])
        raise MotionFileError(origin, f"frame {frame} holds NaN or infinite values")
    return values.reshape(len(rows), num_channels), frame_time


def _is_number(word: str) -> bool:
    """Whether `float` reads `word`."""
    try:
        float(word)
    except ValueError:
        return False
    return True


def _euler_to_matrix(angles_deg: torch.Tensor, axes: list[str]) -> torch.Tensor:
    """Rotation matrices (T, 3, 3) from (T, k) angles in degrees about `axes`, in the listed order."""
    result = torch.eye(3, dtype=torch.float64).expand(angles_deg.shape[0], 3, 3)
    for column, axis in enumerate(axes):
        vector = torch.tensor(_AXES[axis], dtype=torch.float64) * torch.deg2rad(angles_deg[:, column : column + 1])
        result = result @ axis_angle_to_matrix(vector)
    return result


def parse_bvh(text: str, unit_scale: float = 0.01, origin: str = "<bvh text>") -> SourceMotion:
    """Parse BVH text into a `SourceMotion` (local rotations, root positions in metres, frame times).

    Args:
        text: the file's contents.
        unit_scale: metres per file unit; 0.01 for centimetres (ACCAD, Boxing_Toes), ``0.0254 / 0.45`` for
            CMU's ASF-derived units. Defaults to 0.01.
        origin: a name for error messages.

    Returns:
        The motion, at the file's frame time.

    Raises:
        MotionFileError: for malformed text (module docstring), naming `origin`.
    """
    if not (math.isfinite(unit_scale) and unit_scale > 0):
        raise ValueError(f"`unit_scale` must be a positive number of metres per unit, got {unit_scale}")
    with reading(origin, "a BVH file"):
        return _parse(text, unit_scale, origin)


def _parse(text: str, unit_scale: float, origin: str) -> SourceMotion:
    """`parse_bvh` once `unit_scale` is checked."""
    head, sep, tail = text.partition("MOTION")
    words = head.split()
    if not sep or not words or words[0].upper() != "HIERARCHY":
        raise MotionFileError(origin, "not a BVH file (expected 'HIERARCHY' ... 'MOTION')")
    tokens = _Tokens(words[1:], origin)
    tokens.expect("ROOT")
    joints: list[_Joint] = []
    _parse_joint(tokens, tokens.next(), -1, joints)
    if any(c.endswith("position") for j in joints[1:] for c in j.channels):
        raise MotionFileError(origin, "only the root may have position channels")
    num_channels = sum(len(j.channels) for j in joints)
    values, frame_time = _parse_motion(("MOTION" + tail).splitlines(), num_channels, origin)
    frames = values.shape[0]

    offsets = torch.tensor([j.offset for j in joints], dtype=torch.float64) * unit_scale
    translations = offsets.expand(frames, -1, -1).clone()
    rotations = torch.eye(3, dtype=torch.float64).repeat(frames, len(joints), 1, 1)
    column = 0
    for index, joint in enumerate(joints):
        block = values[:, column : column + len(joint.channels)]
        column += len(joint.channels)
        rotation_axes = [c[0] for c in joint.channels if c.endswith("rotation")]
        rotation_columns = [i for i, c in enumerate(joint.channels) if c.endswith("rotation")]
        if rotation_axes:
            rotations[:, index] = _euler_to_matrix(block[:, rotation_columns], rotation_axes)
        for i, channel in enumerate(joint.channels):
            if channel.endswith("position"):
                translations[:, index, "xyz".index(channel[0])] = block[:, i] * unit_scale
    finite = torch.isfinite(rotations).flatten(1).all(dim=1) & torch.isfinite(translations).flatten(1).all(dim=1)
    if not finite.all():
        frame = int(torch.nonzero(~finite)[0, 0])
        raise MotionFileError(origin, f"frame {frame} holds values too large for rotations or positions")
    skeleton = Skeleton(
        tuple(j.name for j in joints), tuple(j.parent for j in joints), tuple(map(tuple, offsets.tolist()))
    )
    times = torch.arange(frames, dtype=torch.float64) * frame_time
    return SourceMotion(skeleton, rotations, translations[:, 0], times)


def read_bvh(path: str | Path, unit_scale: float = 0.01) -> SourceMotion:
    """Read a BVH file (see `parse_bvh`); a missing file raises FileNotFoundError naming it.

    Raises:
        FileNotFoundError: no such file.
        MotionFileError: an empty, oversized or malformed file (`parse_bvh`).
    """
    path = Path(path)
    return parse_bvh(read_text(path, "BVH file"), unit_scale, origin=str(path))
