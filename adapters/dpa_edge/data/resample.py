"""Resampling a motion to a fixed frame rate by each frame's own time: slerp rotations, lerp positions."""

from __future__ import annotations

import math

import torch

from dpa_edge.data.motion import FPS, SourceMotion
from dpa_edge.model.rotations import axis_angle_to_matrix, matrix_to_axis_angle

__all__ = ["frame_times_from_rate", "resample", "resample_motion", "slerp_matrices"]

# An output frame may lie this fraction of a frame past the last input time (rounded frame durations,
# e.g. DeepMimic's 0.033332 s for 1/30 s); it takes the last input frame.
_FRAME_TOLERANCE = 1e-2


def _check_rate(fps: float, name: str) -> None:
    """Refuse a frame rate that cannot be resampled (not a positive finite number)."""
    if isinstance(fps, bool) or not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"`{name}` must be a positive finite frame rate, got {fps!r}")


def frame_times_from_rate(num_frames: int, fps: float, name: str = "fps") -> torch.Tensor:
    """Times (T,) of `num_frames` frames at a constant rate, refusing a rate that cannot be resampled."""
    _check_rate(fps, name)
    return torch.arange(num_frames, dtype=torch.float64) / float(fps)


def slerp_matrices(start: torch.Tensor, end: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Geodesic interpolation ``start @ exp(weight * log(start^T end))`` of rotation matrices (..., 3, 3)."""
    relative = matrix_to_axis_angle(start.transpose(-1, -2) @ end)
    return start @ axis_angle_to_matrix(relative * weight[..., None])


def resample(
    frame_times: torch.Tensor, rotations: torch.Tensor, positions: torch.Tensor, fps: float = FPS
) -> tuple[torch.Tensor, torch.Tensor]:
    """Resample (T, J, 3, 3) rotations and (T, ..., 3) positions given at `frame_times` to `fps`.

    Output frame k is at time ``k / fps`` for every k with ``k / fps <= frame_times[-1]``, so the first frame
    is kept and an exact divisor of the source rate picks source frames unchanged (60 -> 30 fps keeps
    every other frame). Rotations are slerped and positions linearly interpolated between the two
    surrounding source frames.

    Args:
        frame_times: (T,) seconds, strictly increasing, starting at 0.
        rotations: (T, J, 3, 3) rotation matrices.
        positions: (T, ..., 3) positions.
        fps: the output frame rate; defaults to 30.

    Returns:
        ``(rotations, positions)`` at the new rate.
    """
    _check_rate(fps, "fps")
    times = frame_times.to(torch.float64)
    frames = rotations.shape[0]
    if times.dim() != 1 or not frames or times.numel() != frames or positions.shape[0] != frames:
        raise ValueError(
            f"`frame_times` {tuple(times.shape)}, `rotations` {tuple(rotations.shape)} and `positions` "
            f"{tuple(positions.shape)} must share a non-zero first dimension T"
        )
    steps = times[1:] - times[:-1]
    if not bool(torch.isfinite(times).all()) or float(times[0]) != 0.0 or bool((steps <= 0).any()):
        raise ValueError("`frame_times` must be finite, start at 0 and increase strictly to be resampled")
    if times.numel() == 1:
        return rotations.clone(), positions.clone()
    count = math.floor(float(times[-1]) * fps + _FRAME_TOLERANCE) + 1
    targets = torch.arange(count, dtype=torch.float64) / fps
    left = (torch.searchsorted(times, targets, right=True) - 1).clamp(0, times.numel() - 2)
    weight = ((targets - times[left]) / steps[left]).clamp(0.0, 1.0).to(rotations.dtype)
    rot_weight = weight.reshape(-1, *([1] * (rotations.dim() - 3))).expand(rotations[left].shape[:-2])
    new_rotations = slerp_matrices(rotations[left], rotations[left + 1], rot_weight)
    pos_weight = weight.reshape(-1, *([1] * (positions.dim() - 1))).to(positions.dtype)
    new_positions = torch.lerp(positions[left], positions[left + 1], pos_weight)
    return new_rotations, new_positions


def resample_motion(motion: SourceMotion, fps: float = FPS) -> SourceMotion:
    """A `SourceMotion` resampled to `fps` (see `resample`)."""
    rotations, roots = resample(motion.frame_times, motion.local_rotations, motion.root_positions, fps)
    times = torch.arange(rotations.shape[0], dtype=torch.float64) / fps
    return SourceMotion(motion.skeleton, rotations, roots, times)
