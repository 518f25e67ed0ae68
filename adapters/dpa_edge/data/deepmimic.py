"""DeepMimic motion files (pybullet_data/data/motions/*.txt) and the humanoid's URDF skeleton.

A motion file is JSON ``{"Loop": "wrap" | "none", "Frames": [[44 floats], ...]}``; each frame is its own
duration (seconds to the next frame; the last frame's is unused and often 0), the root position (3, Y-up,
metres) and root quaternion, then the joints in `DEEPMIMIC_FRAME_JOINTS` order: a (w, x, y, z) quaternion
for spherical joints (normalised here: several files store non-unit ones) and one angle in radians about
the URDF's hinge axis (local z) for knees and elbows. The humanoid faces +x with its right side at +z.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import torch

from dpa_edge.data.motion import SourceMotion
from dpa_edge.model.rotations import axis_angle_to_matrix, quaternion_normalize, quaternion_to_matrix
from dpa_edge.model.skeleton import Skeleton

__all__ = [
    "DEEPMIMIC_FRAME_JOINTS",
    "DEEPMIMIC_GLOBAL_SCALING",
    "DeepMimicHumanoid",
    "parse_deepmimic_motion",
    "read_deepmimic_motion",
    "read_humanoid_urdf",
]

DEEPMIMIC_GLOBAL_SCALING = 0.25
"""pybullet's DeepMimic environments load humanoid.urdf with ``globalScaling=0.25``."""

DEEPMIMIC_FRAME_JOINTS: tuple[str, ...] = (
    "chest", "neck", "right_hip", "right_knee", "right_ankle", "right_shoulder", "right_elbow",
    "left_hip", "left_knee", "left_ankle", "left_shoulder", "left_elbow",
)  # fmt: skip
"""The joints of a DeepMimic frame after duration, root position and root quaternion, in file order."""

_FRAME_WIDTH = 44
_LOOP_VALUES = ("wrap", "none")


@dataclass(frozen=True)
class DeepMimicHumanoid:
    """The humanoid's tree from its URDF and the hinge axis of each revolute joint.

    Attributes:
        skeleton: the links as joints (``root`` first), rest offsets in metres after global scaling.
        hinge_axes: revolute joint name -> unit axis in the joint's frame.
    """

    skeleton: Skeleton
    hinge_axes: dict[str, tuple[float, float, float]]


def _floats(text: str | None, what: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in (text or "").split())
    except ValueError:
        raise ValueError(f"{what}: expected numbers, got {text!r}") from None


def read_humanoid_urdf(path: str | Path, global_scaling: float = DEEPMIMIC_GLOBAL_SCALING) -> DeepMimicHumanoid:
    """Read the DeepMimic humanoid's joint tree, offsets (joint origins times `global_scaling`) and hinges.

    The shipped file has NUL bytes after its XML; they are stripped. Fixed joints (the wrists) are kept as
    joints with an identity rotation; the fixed ``base -> root`` joint becomes the tree's root.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"URDF file not found: {path}")
    if not (math.isfinite(global_scaling) and global_scaling > 0):
        raise ValueError(f"`global_scaling` must be positive, got {global_scaling}")
    xml = path.read_bytes().replace(b"\x00", b"").decode("utf-8")
    robot = ET.fromstring(xml)
    names, parents, offsets = ["root"], [-1], [(0.0, 0.0, 0.0)]
    hinges: dict[str, tuple[float, float, float]] = {}
    for joint in robot.iter("joint"):
        name, child = joint.get("name"), joint.find("child").get("link")
        parent = joint.find("parent").get("link")
        if child == "root":
            continue
        if parent not in names:
            raise ValueError(f"{path}: joint {name!r} comes before its parent link {parent!r}")
        origin = joint.find("origin")
        xyz = _floats(origin.get("xyz") if origin is not None else "0 0 0", f"{path}: joint {name!r} origin")
        names.append(child)
        parents.append(names.index(parent))
        offsets.append(tuple(v * global_scaling for v in xyz))
        if joint.get("type") == "revolute":
            hinges[child] = _floats(joint.find("axis").get("xyz"), f"{path}: joint {name!r} axis")
    return DeepMimicHumanoid(Skeleton(tuple(names), tuple(parents), tuple(offsets)), hinges)


def _frame_times(durations: torch.Tensor, origin: str) -> torch.Tensor:
    """Frame times from per-frame durations; every frame but the last must have a positive duration."""
    used = durations[:-1]
    bad = torch.nonzero(~(torch.isfinite(used) & (used > 0))).flatten()
    if bad.numel():
        i = int(bad[0])
        raise ValueError(
            f"{origin}: frame {i} has duration {float(used[i])}; every frame but the last needs a positive "
            "finite duration (seconds to the next frame) to be resampled"
        )
    return torch.cat((torch.zeros(1, dtype=torch.float64), torch.cumsum(used, 0)))


def parse_deepmimic_motion(
    data: dict, humanoid: DeepMimicHumanoid, origin: str = "<motion>"
) -> tuple[SourceMotion, bool]:
    """Turn a decoded DeepMimic motion file into a `SourceMotion` on `humanoid` plus its loop flag.

    Args:
        data: the JSON object with ``Loop`` and ``Frames``.
        humanoid: the skeleton from `read_humanoid_urdf`.
        origin: a name for error messages.

    Returns:
        ``(motion, wraps)``: the motion at its own frame times and whether the file marks it ``"wrap"``.
    """
    for key in ("Loop", "Frames"):
        if key not in data:
            raise ValueError(f"{origin}: missing key {key!r} (a DeepMimic motion has 'Loop' and 'Frames')")
    if data["Loop"] not in _LOOP_VALUES:
        raise ValueError(f"{origin}: 'Loop' must be one of {_LOOP_VALUES}, got {data['Loop']!r}")
    frames = torch.tensor(data["Frames"], dtype=torch.float64)
    if frames.dim() != 2 or frames.shape[1] != _FRAME_WIDTH or frames.shape[0] == 0:
        raise ValueError(
            f"{origin}: 'Frames' must be a non-empty list of {_FRAME_WIDTH}-number frames, got {tuple(frames.shape)}"
        )
    skeleton = humanoid.skeleton
    missing = [name for name in DEEPMIMIC_FRAME_JOINTS if name not in skeleton.names]
    if missing:
        raise ValueError(f"{origin}: `humanoid` lacks the DeepMimic joints {missing}")
    rotations = torch.eye(3, dtype=torch.float64).repeat(frames.shape[0], skeleton.num_joints, 1, 1)
    rotations[:, 0] = quaternion_to_matrix(quaternion_normalize(frames[:, 4:8]))
    column = 8
    for name in DEEPMIMIC_FRAME_JOINTS:
        index = skeleton.names.index(name)
        if name in humanoid.hinge_axes:
            axis = torch.tensor(humanoid.hinge_axes[name], dtype=torch.float64)
            rotations[:, index] = axis_angle_to_matrix(frames[:, column : column + 1] * axis)
            column += 1
        else:
            rotations[:, index] = quaternion_to_matrix(quaternion_normalize(frames[:, column : column + 4]))
            column += 4
    times = _frame_times(frames[:, 0], origin)
    return SourceMotion(skeleton, rotations, frames[:, 1:4].clone(), times), data["Loop"] == "wrap"


def read_deepmimic_motion(path: str | Path, humanoid: DeepMimicHumanoid) -> tuple[SourceMotion, bool]:
    """Read a DeepMimic motion file (see `parse_deepmimic_motion`); a missing file raises FileNotFoundError."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"DeepMimic motion file not found: {path}")
    return parse_deepmimic_motion(json.loads(path.read_text()), humanoid, origin=str(path))
