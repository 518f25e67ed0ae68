"""SMPL kinematic tree (EDGE's 24 joints, the paper's 22), forward kinematics and Y-up -> Z-up handling.

The rest offsets are EDGE's (Y-up, metres). EDGE turns AIST++'s Y-up motion into Z-up by rotating the root
only (orientation and position); the offsets stay Y-up, so the whole body turns with the root.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from dpa_edge.model.rotations import quaternion_to_matrix

__all__ = [
    "SMPL_22",
    "SMPL_24",
    "SMPL_JOINT_NAMES",
    "SMPL_OFFSETS",
    "SMPL_PARENTS",
    "Y_UP_TO_Z_UP_QUATERNION",
    "Skeleton",
    "forward_kinematics",
    "points_y_up_to_z_up",
    "points_z_up_to_y_up",
    "skeleton_for_joints",
    "y_up_to_z_up",
    "z_up_to_y_up",
]

SMPL_JOINT_NAMES: tuple[str, ...] = (
    "root", "lhip", "rhip", "belly", "lknee", "rknee", "spine", "lankle", "rankle", "chest", "ltoes", "rtoes",
    "neck", "linshoulder", "rinshoulder", "head", "lshoulder", "rshoulder", "lelbow", "relbow", "lwrist",
    "rwrist", "lhand", "rhand",
)  # fmt: skip

SMPL_PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
)  # fmt: skip

SMPL_OFFSETS: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.0, 0.0),
    (0.05858135, -0.08228004, -0.01766408),
    (-0.06030973, -0.09051332, -0.01354254),
    (0.00443945, 0.12440352, -0.03838522),
    (0.04345142, -0.38646945, 0.008037),
    (-0.04325663, -0.38368791, -0.00484304),
    (0.00448844, 0.1379564, 0.02682033),
    (-0.01479032, -0.42687458, -0.037428),
    (0.01905555, -0.4200455, -0.03456167),
    (-0.00226458, 0.05603239, 0.00285505),
    (0.04105436, -0.06028581, 0.12204243),
    (-0.03483987, -0.06210566, 0.13032329),
    (-0.0133902, 0.21163553, -0.03346758),
    (0.07170245, 0.11399969, -0.01889817),
    (-0.08295366, 0.11247234, -0.02370739),
    (0.01011321, 0.08893734, 0.05040987),
    (0.12292141, 0.04520509, -0.019046),
    (-0.11322832, 0.04685326, -0.00847207),
    (0.2553319, -0.01564902, -0.02294649),
    (-0.26012748, -0.01436928, -0.03126873),
    (0.26570925, 0.01269811, -0.00737473),
    (-0.26910836, 0.00679372, -0.00602676),
    (0.08669055, -0.01063603, -0.01559429),
    (-0.0887537, -0.00865157, -0.01010708),
)
"""EDGE's SMPL rest offsets of each joint from its parent, Y-up, metres (24 x 3)."""

Y_UP_TO_Z_UP_QUATERNION: tuple[float, float, float, float] = (0.7071068, 0.7071068, 0.0, 0.0)
"""EDGE's (w, x, y, z) quaternion that turns Y-up into Z-up: +90 degrees about x, (x, y, z) -> (x, -z, y)."""


@dataclass(frozen=True)
class Skeleton:
    """A kinematic tree: joint names, parent indices (-1 for the root, parents before children), rest offsets.

    Attributes:
        names: joint names, in joint order.
        parents: each joint's parent index; joint 0 is the root (parent -1).
        offsets: each joint's rest offset from its parent (the root's is ignored), metres.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: tuple[tuple[float, float, float], ...]

    def __post_init__(self) -> None:
        n = len(self.names)
        if len(self.parents) != n or len(self.offsets) != n:
            raise ValueError(
                f"`names`, `parents` and `offsets` must have one entry per joint, got {n}, "
                f"{len(self.parents)} and {len(self.offsets)}"
            )
        if n == 0 or self.parents[0] != -1:
            raise ValueError(f"joint 0 must be the root with parent -1, got parents {self.parents[:1]}")
        for joint, parent in enumerate(self.parents[1:], start=1):
            if not 0 <= parent < joint:
                raise ValueError(
                    f"`parents[{joint}]` must be in [0, {joint - 1}] (parents before children), got {parent}"
                )

    @property
    def num_joints(self) -> int:
        """The number of joints J."""
        return len(self.names)

    def offsets_tensor(self, dtype: torch.dtype | None = None, device: torch.device | None = None) -> torch.Tensor:
        """The rest offsets as a (J, 3) tensor."""
        return torch.tensor(self.offsets, dtype=dtype or torch.get_default_dtype(), device=device)

    def subset(self, num_joints: int) -> Skeleton:
        """The tree of the first `num_joints` joints (each must keep its parent)."""
        if not 1 <= num_joints <= self.num_joints:
            raise ValueError(f"`num_joints` must be in [1, {self.num_joints}], got {num_joints}")
        return Skeleton(self.names[:num_joints], self.parents[:num_joints], self.offsets[:num_joints])


SMPL_24 = Skeleton(SMPL_JOINT_NAMES, SMPL_PARENTS, SMPL_OFFSETS)
"""EDGE's 24-joint SMPL skeleton."""

SMPL_22 = SMPL_24.subset(22)
"""The paper's 22-joint SMPL skeleton: SMPL_24 without the hands (lhand, rhand)."""

_SKELETONS_BY_JOINTS = {22: SMPL_22, 24: SMPL_24}


def skeleton_for_joints(num_joints: int) -> Skeleton:
    """The SMPL skeleton with `num_joints` joints (22 or 24)."""
    if num_joints not in _SKELETONS_BY_JOINTS:
        raise ValueError(
            f"cannot infer an SMPL skeleton for {num_joints} joints: expected one of "
            f"{sorted(_SKELETONS_BY_JOINTS)}; pass `skeleton=` for another tree"
        )
    return _SKELETONS_BY_JOINTS[num_joints]


def forward_kinematics(
    local_rotations: torch.Tensor, root_positions: torch.Tensor, skeleton: Skeleton | None = None
) -> torch.Tensor:
    """Joint positions from local joint rotations and the root position, as EDGE's SMPL FK.

    ``R_i = R_parent @ r_i`` and ``p_i = R_parent @ offset_i + p_parent``, with the root at `root_positions`.

    Args:
        local_rotations: (..., J, 3, 3) rotation of each joint relative to its parent (the root's is global).
        root_positions: (..., 3) root translation.
        skeleton: the tree; ``None`` infers SMPL_22 or SMPL_24 from J.

    Returns:
        (..., J, 3) joint positions, in the frame of the root rotation and position.
    """
    if local_rotations.dim() < 3 or local_rotations.shape[-2:] != (3, 3):
        raise ValueError(f"`local_rotations` must be (..., J, 3, 3), got {tuple(local_rotations.shape)}")
    batch, num_joints = local_rotations.shape[:-3], local_rotations.shape[-3]
    if tuple(root_positions.shape) != (*batch, 3):
        raise ValueError(
            f"`root_positions` must be (..., 3) with the batch shape of `local_rotations` {tuple(batch)}, "
            f"got {tuple(root_positions.shape)}"
        )
    skeleton = skeleton_for_joints(num_joints) if skeleton is None else skeleton
    if skeleton.num_joints != num_joints:
        raise ValueError(f"`skeleton` has {skeleton.num_joints} joints but `local_rotations` has {num_joints}")
    offsets = skeleton.offsets_tensor(local_rotations.dtype, local_rotations.device)
    global_rotations = [local_rotations[..., 0, :, :]]
    positions = [root_positions]
    for joint in range(1, num_joints):
        parent = skeleton.parents[joint]
        parent_rotation = global_rotations[parent]
        positions.append(positions[parent] + parent_rotation @ offsets[joint])
        global_rotations.append(parent_rotation @ local_rotations[..., joint, :, :])
    return torch.stack(positions, dim=-2)


def _y_up_to_z_up_matrix(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """EDGE's Y-up -> Z-up rotation as a (3, 3) matrix (from its quaternion, so the numbers match)."""
    return quaternion_to_matrix(torch.tensor(Y_UP_TO_Z_UP_QUATERNION, dtype=dtype, device=device))


def points_y_up_to_z_up(points: torch.Tensor) -> torch.Tensor:
    """Map Y-up points (..., 3) to Z-up: (x, y, z) -> (x, -z, y), as EDGE does to the root position."""
    if points.shape[-1:] != (3,):
        raise ValueError(f"`points` must be (..., 3), got {tuple(points.shape)}")
    x, y, z = points.unbind(-1)
    return torch.stack((x, -z, y), dim=-1)


def points_z_up_to_y_up(points: torch.Tensor) -> torch.Tensor:
    """Map Z-up points (..., 3) back to Y-up: (x, y, z) -> (x, z, -y) (the dance metrics' input frame)."""
    if points.shape[-1:] != (3,):
        raise ValueError(f"`points` must be (..., 3), got {tuple(points.shape)}")
    x, y, z = points.unbind(-1)
    return torch.stack((x, z, -y), dim=-1)


def _rotate_root(local_rotations: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
    """Left-multiply the root's rotation (joint 0 of (..., J, 3, 3)) by `rotation` (3, 3)."""
    if local_rotations.dim() < 3 or local_rotations.shape[-2:] != (3, 3):
        raise ValueError(f"`local_rotations` must be (..., J, 3, 3), got {tuple(local_rotations.shape)}")
    root = rotation @ local_rotations[..., :1, :, :]
    return torch.cat((root, local_rotations[..., 1:, :, :]), dim=-3)


def y_up_to_z_up(local_rotations: torch.Tensor, root_positions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """EDGE's Y-up -> Z-up conversion of a motion: turn the root orientation and position +90 deg about x.

    ``q_root <- [0.7071068, 0.7071068, 0, 0] (x) q_root`` and ``(x, y, z) -> (x, -z, y)``; the other joints'
    local rotations and the skeleton's offsets are unchanged, so FK positions turn with the root.

    Args:
        local_rotations: (..., J, 3, 3) local joint rotations, Y-up.
        root_positions: (..., 3) root positions, Y-up.

    Returns:
        The Z-up ``(local_rotations, root_positions)``.
    """
    rotation = _y_up_to_z_up_matrix(local_rotations.dtype, local_rotations.device)
    return _rotate_root(local_rotations, rotation), points_y_up_to_z_up(root_positions)


def z_up_to_y_up(local_rotations: torch.Tensor, root_positions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Undo `y_up_to_z_up`: rotate the root orientation and position by -90 degrees about x."""
    rotation = _y_up_to_z_up_matrix(local_rotations.dtype, local_rotations.device).transpose(-1, -2)
    return _rotate_root(local_rotations, rotation), points_z_up_to_y_up(root_positions)
