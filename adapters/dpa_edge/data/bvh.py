"""A BVH (Biovision hierarchy) reader: skeleton, per-joint channel orders, frames and frame time.

Conventions read from the format: each joint's local transform is ``T(offset) R``, with ``R`` the product
of its rotation channels in the listed order (``Zrotation Xrotation Yrotation`` gives ``Rz @ Rx @ Ry``),
angles in degrees; position channels replace the joint's offset (exporters put the first frame's root
position in the root OFFSET, so adding both would double it). End Sites become channel-less joints named
``<parent>_End``. BVH carries no unit: `unit_scale` gives metres per file unit (centimetres: 0.01).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch

from dpa_edge.data.motion import SourceMotion
from dpa_edge.rotations import axis_angle_to_matrix
from dpa_edge.skeleton import Skeleton

__all__ = ["parse_bvh", "read_bvh"]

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
            raise ValueError(f"{self.origin}: the HIERARCHY section ends early")
        self.pos += 1
        return self.words[self.pos - 1]

    def expect(self, word: str) -> None:
        got = self.next()
        if got.upper() != word.upper():
            raise ValueError(f"{self.origin}: expected {word!r} in the HIERARCHY section, got {got!r}")

    def floats(self, count: int) -> tuple[float, ...]:
        words = [self.next() for _ in range(count)]
        try:
            return tuple(float(w) for w in words)
        except ValueError:
            raise ValueError(f"{self.origin}: expected {count} numbers, got {words}") from None


def _parse_joint(tokens: _Tokens, name: str, parent: int, joints: list[_Joint]) -> None:
    """Parse one ``{ OFFSET CHANNELS children }`` block into `joints` (depth first, parents first)."""
    tokens.expect("{")
    tokens.expect("OFFSET")
    offset = tokens.floats(3)
    tokens.expect("CHANNELS")
    count_word = tokens.next()
    if not count_word.isdigit():
        raise ValueError(f"{tokens.origin}: joint {name!r} has a non-integer channel count {count_word!r}")
    channels = tuple(tokens.next().lower() for _ in range(int(count_word)))
    unknown = [c for c in channels if c not in _CHANNELS]
    if unknown:
        raise ValueError(f"{tokens.origin}: joint {name!r} has unknown channels {unknown}; allowed {sorted(_CHANNELS)}")
    index = len(joints)
    joints.append(_Joint(name, parent, offset, channels))
    while True:
        word = tokens.next()
        if word == "}":
            return
        if word.upper() == "JOINT":
            _parse_joint(tokens, tokens.next(), index, joints)
        elif word.upper() == "END":
            tokens.expect("Site")
            tokens.expect("{")
            tokens.expect("OFFSET")
            joints.append(_Joint(f"{name}_End", index, tokens.floats(3), ()))
            tokens.expect("}")
        else:
            raise ValueError(f"{tokens.origin}: unexpected {word!r} inside joint {name!r}")


def _parse_motion(lines: list[str], num_channels: int, origin: str) -> tuple[torch.Tensor, float]:
    """Parse the MOTION section: (frames, channels) values and the frame time in seconds."""
    if len(lines) < 3 or not lines[1].lower().startswith("frames:") or not lines[2].lower().startswith("frame time:"):
        raise ValueError(f"{origin}: the MOTION section must start with 'Frames:' and 'Frame Time:' lines")
    declared = int(lines[1].split(":", 1)[1])
    frame_time = float(lines[2].split(":", 1)[1])
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise ValueError(f"{origin}: 'Frame Time' must be a positive number of seconds, got {frame_time}")
    rows = [line.split() for line in lines[3:] if line.strip()]
    bad = [i for i, row in enumerate(rows) if len(row) != num_channels]
    if bad:
        raise ValueError(
            f"{origin}: frame {bad[0]} has {len(rows[bad[0]])} values, the hierarchy declares {num_channels} channels"
        )
    # Some exporters declare one frame less than they write (Boxing_Toes.bvh: 3069 declared, 3070 written);
    # every complete frame is kept, a file shorter than declared is truncated and refused.
    if len(rows) < declared:
        raise ValueError(f"{origin}: 'Frames: {declared}' declared but only {len(rows)} frame lines found")
    values = torch.tensor([[float(v) for v in row] for row in rows], dtype=torch.float64)
    return values.reshape(len(rows), num_channels), frame_time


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
    """
    if not (math.isfinite(unit_scale) and unit_scale > 0):
        raise ValueError(f"`unit_scale` must be a positive number of metres per unit, got {unit_scale}")
    head, sep, tail = text.partition("MOTION")
    words = head.split()
    if not sep or not words or words[0].upper() != "HIERARCHY":
        raise ValueError(f"{origin}: not a BVH file (expected 'HIERARCHY' ... 'MOTION')")
    tokens = _Tokens(words[1:], origin)
    tokens.expect("ROOT")
    joints: list[_Joint] = []
    _parse_joint(tokens, tokens.next(), -1, joints)
    if any(c.endswith("position") for j in joints[1:] for c in j.channels):
        raise ValueError(f"{origin}: only the root may have position channels")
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
    skeleton = Skeleton(
        tuple(j.name for j in joints), tuple(j.parent for j in joints), tuple(map(tuple, offsets.tolist()))
    )
    times = torch.arange(frames, dtype=torch.float64) * frame_time
    return SourceMotion(skeleton, rotations, translations[:, 0], times)


def read_bvh(path: str | Path, unit_scale: float = 0.01) -> SourceMotion:
    """Read a BVH file (see `parse_bvh`); a missing file raises FileNotFoundError naming it."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"BVH file not found: {path}")
    return parse_bvh(path.read_text(encoding="utf-8", errors="replace"), unit_scale, origin=str(path))
