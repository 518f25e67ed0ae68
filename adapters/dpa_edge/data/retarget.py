"""Retargeting a source skeleton's motion to SMPL-22 by bone directions, and its joint-angle check.

Method, per frame:

1. Source FK gives every joint's global position and frame; a constant rotation ``A`` relabels the source
   axes as SMPL's (x left, y up, z forward), found from the rest pose (left = left hip - right hip).
2. Each SMPL joint takes the global frame of its source joint (or a slerp between two source frames, to
   split one source spine joint over SMPL's three; unmapped joints keep their parent's frame).
3. Limbs aim: the SMPL bone to the joint's child is turned to point exactly along the source bone, with a
   constant rest correction (e.g. DeepMimic's hanging arms vs SMPL's T-pose) and the twist of the source
   frame. So knee and elbow flexion and the limbs' global directions are the source's.
4. The spine (hip centre -> neck) is swung to the source's direction, the root placed so that the SMPL hip
   centre follows the source's scaled by the leg-length ratio, and the result turned Y-up -> Z-up.

`joint_angles` measures knee, elbow, hip and shoulder flexion (the last two against the spine) from joint
positions alone, so that source and SMPL can be compared whatever their rest poses and orientations.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch

from dpa_edge.data.motion import SourceMotion
from dpa_edge.data.resample import slerp_matrices
from dpa_edge.model.skeleton import SMPL_22, Skeleton, forward_kinematics, y_up_to_z_up

__all__ = ["ANGLE_NAMES", "RetargetMap", "angle_errors", "joint_angles", "retarget", "source_fk"]

ANGLE_NAMES: tuple[str, ...] = (
    "lknee", "rknee", "lelbow", "relbow", "lhip", "rhip", "lshoulder", "rshoulder",
)  # fmt: skip
"""The joint angles `joint_angles` returns, in order (flexion; hips and shoulders against the spine)."""

# SMPL joint -> the child its bone points to, for joints whose bone can aim along a source bone.
_AIM_CHILD = {
    "lhip": "lknee", "rhip": "rknee", "lknee": "lankle", "rknee": "rankle", "neck": "head",
    "linshoulder": "lshoulder", "rinshoulder": "rshoulder", "lshoulder": "lelbow", "rshoulder": "relbow",
    "lelbow": "lwrist", "relbow": "rwrist",
}  # fmt: skip
_SPINE = ("belly", "spine", "chest")
# Joints `joint_angles` needs, by SMPL name.
ANGLE_JOINTS: tuple[str, ...] = (
    "lhip", "rhip", "lknee", "rknee", "lankle", "rankle", "lshoulder", "rshoulder", "lelbow", "relbow",
    "lwrist", "rwrist", "neck",
)  # fmt: skip

Frame = str | tuple[str, str, float]
"""A source joint name, or ``(a, b, fraction)``: the frame slerped from joint a's towards joint b's."""


@dataclass(frozen=True)
class RetargetMap:
    """How a source skeleton drives SMPL-22 (names are SMPL's `SMPL_JOINT_NAMES` and the source's).

    Attributes:
        frames: SMPL joint -> the source frame it copies; must include ``root`` and the spine (``belly``,
            ``spine``, ``chest``). Missing joints keep their parent's orientation (a zero local rotation).
        aims: SMPL joint (one of `_AIM_CHILD`) -> source bone ``(from, to)`` its bone points along.
        angle_joints: SMPL name -> source joint, for every name in `ANGLE_JOINTS`, used for the hip
            centre, leg length, spine direction and the angle check.
    """

    frames: Mapping[str, Frame]
    aims: Mapping[str, tuple[str, str]]
    angle_joints: Mapping[str, str]

    def validate(self, skeleton: Skeleton) -> None:
        """Raise a ValueError naming the first entry that refers to a joint `skeleton` lacks."""
        smpl = set(SMPL_22.names)
        required = {"root", *_SPINE}
        if not required <= set(self.frames):
            raise ValueError(f"`frames` must map {sorted(required)}, missing {sorted(required - set(self.frames))}")
        if not set(ANGLE_JOINTS) <= set(self.angle_joints):
            raise ValueError(f"`angle_joints` must map {sorted(set(ANGLE_JOINTS) - set(self.angle_joints))}")
        bad_aims = sorted(set(self.aims) - set(_AIM_CHILD))
        if bad_aims or not set(self.frames) <= smpl:
            raise ValueError(f"unknown SMPL joints in the map: {bad_aims or sorted(set(self.frames) - smpl)}")
        unframed = sorted(set(self.aims) - set(self.frames))
        if unframed:
            raise ValueError(f"`aims` entries {unframed} need `frames` entries for their twist")
        names = [f if isinstance(f, str) else f[0] for f in self.frames.values()]
        names += [f[1] for f in self.frames.values() if not isinstance(f, str)]
        names += [n for bone in self.aims.values() for n in bone] + list(self.angle_joints.values())
        missing = [n for n in names if n not in skeleton.names]
        if missing:
            raise ValueError(f"the source skeleton has no joint {missing[0]!r}; it has {list(skeleton.names)}")


def source_fk(motion: SourceMotion) -> tuple[torch.Tensor, torch.Tensor]:
    """Global positions (T, J, 3) and frames (T, J, 3, 3) of a source motion."""
    skeleton = motion.skeleton
    positions = forward_kinematics(motion.local_rotations, motion.root_positions, skeleton)
    frames = [motion.local_rotations[:, 0]]
    for joint in range(1, skeleton.num_joints):
        frames.append(frames[skeleton.parents[joint]] @ motion.local_rotations[:, joint])
    return positions, torch.stack(frames, dim=1)


def _unit(v: torch.Tensor) -> torch.Tensor:
    return v / torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp_min(1e-12)


def _swing(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """The smallest rotation (..., 3, 3) taking direction u to direction v (a half-turn if opposite)."""
    u, v = torch.broadcast_tensors(_unit(u), _unit(v))
    axis = torch.linalg.cross(u, v, dim=-1)
    cos = (u * v).sum(-1)
    # For opposite directions any axis perpendicular to u works: take u x (x or y, whichever is further).
    helper = torch.where(
        u[..., :1].abs() < 0.9,
        torch.tensor([1.0, 0.0, 0.0], dtype=u.dtype),
        torch.tensor([0.0, 1.0, 0.0], dtype=u.dtype),
    )
    fallback = _unit(torch.linalg.cross(u, helper, dim=-1))
    k = torch.zeros(*axis.shape[:-1], 3, 3, dtype=u.dtype)
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
    k = k - k.transpose(-1, -2)
    eye = torch.eye(3, dtype=u.dtype).expand_as(k)
    # Rodrigues with the unnormalised axis: R = I + K + K^2 / (1 + cos).
    rotation = eye + k + k @ k / (1.0 + cos).clamp_min(1e-12)[..., None, None]
    half_turn = 2.0 * fallback[..., :, None] * fallback[..., None, :] - eye
    return torch.where((cos < -1.0 + 1e-9)[..., None, None], half_turn, rotation)


def _rest_positions(skeleton: Skeleton) -> torch.Tensor:
    """Joint positions (J, 3) of the skeleton's rest pose (every rotation the identity), root at 0."""
    eye = torch.eye(3, dtype=torch.float64).expand(skeleton.num_joints, 3, 3)
    return forward_kinematics(eye, torch.zeros(3, dtype=torch.float64), skeleton)


def _axes_to_smpl(skeleton: Skeleton, amap: RetargetMap) -> torch.Tensor:
    """The rotation A whose columns are the source's left, up (+y) and forward axes (SMPL's x, y, z)."""
    rest = _rest_positions(skeleton)
    names = skeleton.names
    left = rest[names.index(amap.angle_joints["lhip"])] - rest[names.index(amap.angle_joints["rhip"])]
    up = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    left = _unit(left - (left @ up) * up)
    return torch.stack((left, up, torch.linalg.cross(left, up, dim=-1)), dim=-1)


def _frame(frames: torch.Tensor, names: tuple[str, ...], spec: Frame) -> torch.Tensor:
    if isinstance(spec, str):
        return frames[:, names.index(spec)]
    a, b, fraction = frames[:, names.index(spec[0])], frames[:, names.index(spec[1])], spec[2]
    return slerp_matrices(a, b, torch.full(a.shape[:1], float(fraction), dtype=a.dtype))


def _spine_swing(smpl_globals: dict[str, torch.Tensor], root: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The rotation of the SMPL spine (belly up) that points hip centre -> neck along `target` (T, 3).

    With ``a`` the fixed pelvis part (hip centre -> belly) and ``v`` the rest (belly -> neck), solve for the
    w with |w| = |v| and a + w parallel to the target, then swing v onto w.
    """
    o = SMPL_22.offsets_tensor(torch.float64)
    n = {name: i for i, name in enumerate(SMPL_22.names)}
    a = root @ (o[n["belly"]] - 0.5 * (o[n["lhip"]] + o[n["rhip"]]))
    v = smpl_globals["belly"] @ o[n["spine"]] + smpl_globals["spine"] @ o[n["chest"]]
    v = v + smpl_globals["chest"] @ o[n["neck"]]
    d = _unit(target)
    ad = (a * d).sum(-1)
    t = ad + torch.sqrt((ad * ad - (a * a).sum(-1) + (v * v).sum(-1)).clamp_min(0.0))
    return _swing(v, t[:, None] * d - a)


def _aimed_globals(
    frames: torch.Tensor, positions: torch.Tensor, rest: torch.Tensor, names: tuple[str, ...], amap: RetargetMap
) -> dict[str, torch.Tensor]:
    """SMPL global frames (T, 3, 3) of the mapped joints: copied source frames, limbs aimed along bones."""
    smpl_offsets = SMPL_22.offsets_tensor(torch.float64)
    result = {name: _frame(frames, names, spec) for name, spec in amap.frames.items()}
    for name, (start, end) in amap.aims.items():
        rest_bone = rest[names.index(end)] - rest[names.index(start)]
        if float(torch.linalg.vector_norm(rest_bone)) < 1e-6:
            raise ValueError(f"`aims[{name!r}]`: the source bone {start!r} -> {end!r} has zero length")
        bone = smpl_offsets[SMPL_22.names.index(_AIM_CHILD[name])]
        aimed = result[name] @ _swing(bone, rest_bone)
        direction = positions[:, names.index(end)] - positions[:, names.index(start)]
        result[name] = _swing(aimed @ bone, direction) @ aimed
    return result


def _local_rotations(smpl_globals: dict[str, torch.Tensor]) -> torch.Tensor:
    """SMPL-22 local rotations (T, 22, 3, 3); joints without a global keep their parent's orientation."""
    chain: list[torch.Tensor] = []
    for i, name in enumerate(SMPL_22.names):
        chain.append(smpl_globals[name] if name in smpl_globals else chain[SMPL_22.parents[i]])
    g = torch.stack(chain, dim=1)
    parents = torch.tensor([0, *SMPL_22.parents[1:]])
    local = g[:, parents].transpose(-1, -2) @ g
    local[:, 0] = g[:, 0]
    return local


def retarget(motion: SourceMotion, amap: RetargetMap) -> tuple[torch.Tensor, torch.Tensor]:
    """Retarget a source motion to SMPL-22 (method in the module docstring).

    Args:
        motion: the source motion (Y-up, metres, rest frames aligned with the world, floor at y = 0).
        amap: which source joints drive which SMPL joints.

    Returns:
        ``(local_rotations (T, 22, 3, 3), root_positions (T, 3))``, float64, Z-up as EDGE.
    """
    skeleton = motion.skeleton
    amap.validate(skeleton)
    names = skeleton.names
    axes = _axes_to_smpl(skeleton, amap)
    positions, frames = source_fk(motion)
    # Relabel the source axes as SMPL's: p' = A^T p, R' = A^T R A (rest frames stay the identity).
    positions = positions @ axes
    frames = axes.transpose(0, 1) @ frames @ axes
    rest = _rest_positions(skeleton) @ axes
    smpl_globals = _aimed_globals(frames, positions, rest, names, amap)

    joint = {k: positions[:, names.index(v)] for k, v in amap.angle_joints.items()}
    hip_centre = 0.5 * (joint["lhip"] + joint["rhip"])
    swing = _spine_swing(smpl_globals, smpl_globals["root"], joint["neck"] - hip_centre)
    for name in _SPINE:
        smpl_globals[name] = swing @ smpl_globals[name]
    local = _local_rotations(smpl_globals)

    smpl_offsets = SMPL_22.offsets_tensor(torch.float64)
    identity = {name: name for name in SMPL_22.names}
    scale = _leg_length(_rest_positions(SMPL_22), SMPL_22.names, identity) / _leg_length(rest, names, amap.angle_joints)
    smpl_hip_centre = local[:, 0] @ (0.5 * (smpl_offsets[1] + smpl_offsets[2]))
    return y_up_to_z_up(local, scale * hip_centre - smpl_hip_centre)


def _leg_length(rest: torch.Tensor, names: tuple[str, ...], joints: Mapping[str, str]) -> torch.Tensor:
    """Thigh + shank length at rest, mean of both sides; `joints` maps SMPL names to `names`."""
    p = {k: rest[names.index(joints[k])] for k in ("lhip", "rhip", "lknee", "rknee", "lankle", "rankle")}
    total = sum(
        torch.linalg.vector_norm(p[f"{s}knee"] - p[f"{s}hip"])
        + torch.linalg.vector_norm(p[f"{s}ankle"] - p[f"{s}knee"])
        for s in "lr"
    )
    return total / 2.0


def _angle(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Angle in degrees between vectors u and v (..., 3)."""
    cos = (_unit(u) * _unit(v)).sum(-1).clamp(-1.0, 1.0)
    return torch.rad2deg(torch.arccos(cos))


def joint_angles(points: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """Rotation-invariant flexion angles (T, 8) in degrees, in `ANGLE_NAMES` order.

    Knees and elbows: the angle between the two bones (0 = straight). Hips and shoulders: the angle between
    the thigh or upper arm and the spine (hip centre -> neck), so 180 means along the spine pointing away.

    Args:
        points: SMPL joint name -> positions (T, 3), for every name in `ANGLE_JOINTS`.
    """
    spine = points["neck"] - 0.5 * (points["lhip"] + points["rhip"])
    angles = []
    for upper, middle, lower in (("hip", "knee", "ankle"), ("shoulder", "elbow", "wrist")):
        for s in "lr":
            angles.append(_angle(points[s + middle] - points[s + upper], points[s + lower] - points[s + middle]))
    for upper, middle in (("hip", "knee"), ("shoulder", "elbow")):
        for s in "lr":
            angles.append(_angle(spine, points[s + middle] - points[s + upper]))
    return torch.stack(angles, dim=-1)


def angle_errors(
    motion: SourceMotion, amap: RetargetMap, local_rotations: torch.Tensor, root_positions: torch.Tensor
) -> torch.Tensor:
    """Absolute joint-angle differences (T, 8) in degrees between a source motion and its SMPL retarget."""
    source_positions, _ = source_fk(motion)
    names = motion.skeleton.names
    source = joint_angles({k: source_positions[:, names.index(v)] for k, v in amap.angle_joints.items()})
    smpl_positions = forward_kinematics(local_rotations, root_positions, SMPL_22)
    smpl = joint_angles({k: smpl_positions[:, SMPL_22.names.index(k)] for k in ANGLE_JOINTS})
    return (source - smpl).abs()
