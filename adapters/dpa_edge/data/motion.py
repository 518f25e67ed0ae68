"""The two motion containers of the data package: a parsed source motion and an SMPL-22 clip."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from dpa_edge.model.representation import FPS  # the frame rate of every clip the package returns (EDGE's, the paper's)
from dpa_edge.model.skeleton import Skeleton

__all__ = ["FPS", "MotionClip", "SourceMotion"]


@dataclass(frozen=True)
class SourceMotion:
    """A motion on its own skeleton, as a parser returns it (float64, Y-up, metres).

    Attributes:
        skeleton: the source tree; rest offsets in metres, every joint's rest frame aligned with the world.
        local_rotations: (T, J, 3, 3) rotation of each joint relative to its parent (the root's is global).
        root_positions: (T, 3) position of joint 0.
        frame_times: (T,) time of each frame in seconds, strictly increasing from 0.
    """

    skeleton: Skeleton
    local_rotations: torch.Tensor
    root_positions: torch.Tensor
    frame_times: torch.Tensor

    def __post_init__(self) -> None:
        frames, joints = self.local_rotations.shape[:2]
        if tuple(self.local_rotations.shape) != (frames, self.skeleton.num_joints, 3, 3):
            raise ValueError(
                f"`local_rotations` must be (T, {self.skeleton.num_joints}, 3, 3), "
                f"got {tuple(self.local_rotations.shape)}"
            )
        if tuple(self.root_positions.shape) != (frames, 3) or tuple(self.frame_times.shape) != (frames,):
            raise ValueError(
                f"`root_positions` must be ({frames}, 3) and `frame_times` ({frames},), got "
                f"{tuple(self.root_positions.shape)} and {tuple(self.frame_times.shape)}"
            )

    @property
    def num_frames(self) -> int:
        """The number of frames T."""
        return self.local_rotations.shape[0]


@dataclass(frozen=True)
class MotionClip:
    """One motion on the SMPL 22-joint skeleton at a fixed frame rate, Z-up as the EDGE adapter uses.

    Tensors are torch float32 so that they feed `dpa_edge.model.skeleton.forward_kinematics` and the model
    directly; ``local_rotations[:, 0]`` is the global root orientation (EDGE's Y-up -> Z-up turn applied).

    Attributes:
        name: a short unique name, e.g. ``"deepmimic_walk"``.
        label: the class, e.g. ``"everyday"`` or ``"dance"``.
        fps: frames per second.
        local_rotations: (T, 22, 3, 3) local joint rotation matrices.
        root_positions: (T, 3) root (pelvis) positions in metres, Z-up, the floor at z = 0.
        source: where the motion comes from: package, version and file, or a path.
        wrap: whether the source marks the clip loopable (DeepMimic's ``"Loop": "wrap"``), so that it may be
            tiled end to end.
    """

    name: str
    label: str
    fps: float
    local_rotations: torch.Tensor
    root_positions: torch.Tensor
    source: str
    wrap: bool = False

    def __post_init__(self) -> None:
        frames = self.local_rotations.shape[0]
        if self.local_rotations.dim() != 4 or tuple(self.local_rotations.shape[1:]) != (22, 3, 3):
            raise ValueError(f"`local_rotations` must be (T, 22, 3, 3), got {tuple(self.local_rotations.shape)}")
        if tuple(self.root_positions.shape) != (frames, 3):
            raise ValueError(f"`root_positions` must be ({frames}, 3), got {tuple(self.root_positions.shape)}")
        if not self.fps > 0:
            raise ValueError(f"`fps` must be positive, got {self.fps}")

    @property
    def num_frames(self) -> int:
        """The number of frames T."""
        return self.local_rotations.shape[0]

    @property
    def duration(self) -> float:
        """The clip's length in seconds, ``T / fps``."""
        return self.num_frames / self.fps
