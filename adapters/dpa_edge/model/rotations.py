"""Rotation conversions on torch tensors of any batch shape: matrices, 6D, axis-angle, quaternions.

Conventions (those of EDGE and pytorch3d):

- matrices act on column vectors, ``v' = R @ v``;
- quaternions are ``(w, x, y, z)`` with the Hamilton product, ``q1 (x) q2`` rotating by ``q2`` first;
- the 6D representation is the first two ROWS of the matrix, ``R[..., :2, :]`` flattened to 6 numbers
  (Zhou et al. 2019, as pytorch3d's ``matrix_to_rotation_6d``); its inverse is Gram-Schmidt on those rows;
- axis-angle is the rotation vector ``angle * unit_axis`` (radians), as SMPL's ``smpl_poses``.

Every function keeps the input's dtype and device and accepts any leading batch shape ``(...)``.
"""

from __future__ import annotations

import torch

__all__ = [
    "axis_angle_to_matrix",
    "axis_angle_to_quaternion",
    "matrix_to_axis_angle",
    "matrix_to_quaternion",
    "matrix_to_rotation_6d",
    "orthonormalize_6d",
    "quaternion_multiply",
    "quaternion_normalize",
    "quaternion_to_axis_angle",
    "quaternion_to_matrix",
    "rotation_6d_to_matrix",
]

# Below this angle (radians) sin(x)/x and its relatives use their Taylor series.
_SMALL_ANGLE = 1e-4


def _check_last_dims(tensor: torch.Tensor, name: str, shape: tuple[int, ...]) -> None:
    """Raise a ValueError unless the trailing dimensions of `tensor` equal `shape`."""
    if not isinstance(tensor, torch.Tensor):
        raise TypeError(f"`{name}` must be a torch.Tensor, got {type(tensor).__name__}")
    if tensor.dim() < len(shape) or tuple(tensor.shape[tensor.dim() - len(shape) :]) != shape:
        wanted = ", ".join(str(s) for s in shape)
        raise ValueError(f"`{name}` must have shape (..., {wanted}), got {tuple(tensor.shape)}")


def matrix_to_rotation_6d(matrix: torch.Tensor) -> torch.Tensor:
    """Convert rotation matrices (..., 3, 3) to the 6D representation (..., 6): the first two rows."""
    _check_last_dims(matrix, "matrix", (3, 3))
    return matrix[..., :2, :].reshape(*matrix.shape[:-2], 6)


def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """Convert 6D rotations (..., 6) to matrices (..., 3, 3) by Gram-Schmidt on the two rows.

    The result does not depend on the scale of either row (nor on the part of row 2 along row 1), so a
    network's raw 6D output always maps to a proper rotation.
    """
    row1, row2 = _gram_schmidt_rows(d6)
    row3 = torch.linalg.cross(row1, row2, dim=-1)
    return torch.stack((row1, row2, row3), dim=-2)


def orthonormalize_6d(d6: torch.Tensor) -> torch.Tensor:
    """6D rotations (..., 6) made those of proper rotations: the first two rows of `rotation_6d_to_matrix`.

    Equal to ``matrix_to_rotation_6d(rotation_6d_to_matrix(d6))`` bit for bit, without the third row.
    """
    return torch.cat(_gram_schmidt_rows(d6), dim=-1)


def _gram_schmidt_rows(d6: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Row 1 normalised, row 2 made orthogonal to it and normalised, each (..., 3)."""
    _check_last_dims(d6, "d6", (6,))
    row1 = torch.nn.functional.normalize(d6[..., :3], dim=-1)
    row2 = d6[..., 3:] - (row1 * d6[..., 3:]).sum(-1, keepdim=True) * row1
    return row1, torch.nn.functional.normalize(row2, dim=-1)


def quaternion_normalize(quaternion: torch.Tensor) -> torch.Tensor:
    """Scale quaternions (..., 4) to unit norm (mocap files often store slightly non-unit ones)."""
    _check_last_dims(quaternion, "quaternion", (4,))
    return torch.nn.functional.normalize(quaternion, dim=-1)


def quaternion_multiply(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``q1 (x) q2`` of (w, x, y, z) quaternions (..., 4), broadcasting batch shapes."""
    _check_last_dims(q1, "q1", (4,))
    _check_last_dims(q2, "q2", (4,))
    w1, x1, y1, z1 = q1.unbind(-1)
    w2, x2, y2, z2 = q2.unbind(-1)
    return torch.stack(
        (
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ),
        dim=-1,
    )


def quaternion_to_matrix(quaternion: torch.Tensor) -> torch.Tensor:
    """Convert (w, x, y, z) quaternions (..., 4) to rotation matrices (..., 3, 3).

    Non-unit quaternions are normalised implicitly (the formula divides by the squared norm).
    """
    _check_last_dims(quaternion, "quaternion", (4,))
    w, x, y, z = quaternion.unbind(-1)
    two_s = 2.0 / (quaternion * quaternion).sum(-1)
    rows = (
        1 - two_s * (y * y + z * z),
        two_s * (x * y - z * w),
        two_s * (x * z + y * w),
        two_s * (x * y + z * w),
        1 - two_s * (x * x + z * z),
        two_s * (y * z - x * w),
        two_s * (x * z - y * w),
        two_s * (y * z + x * w),
        1 - two_s * (x * x + y * y),
    )
    return torch.stack(rows, dim=-1).reshape(*quaternion.shape[:-1], 3, 3)


def matrix_to_quaternion(matrix: torch.Tensor) -> torch.Tensor:
    """Convert rotation matrices (..., 3, 3) to unit (w, x, y, z) quaternions (..., 4) with w >= 0.

    Shepperd's method: of the four algebraically equal formulas, each entry uses the one whose divisor
    (twice the largest of |w|, |x|, |y|, |z|) is best conditioned.
    """
    _check_last_dims(matrix, "matrix", (3, 3))
    m = matrix
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # 4 * (w^2, x^2, y^2, z^2), clamped so that rounding never gives a negative square.
    four_sq = torch.stack(
        (1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22), dim=-1
    ).clamp_min(0.0)
    # Row i is 4 * q_i * q, computed from off-diagonal sums and differences.
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s01, s02, s12 = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    candidates = torch.stack(
        (
            torch.stack((four_sq[..., 0], d21, d02, d10), dim=-1),
            torch.stack((d21, four_sq[..., 1], s01, s02), dim=-1),
            torch.stack((d02, s01, four_sq[..., 2], s12), dim=-1),
            torch.stack((d10, s02, s12, four_sq[..., 3]), dim=-1),
        ),
        dim=-2,
    )
    best = four_sq.argmax(dim=-1, keepdim=True)
    picked = torch.take_along_dim(candidates, best[..., None].expand(*best.shape, 4), dim=-2).squeeze(-2)
    quaternion = picked / (2.0 * four_sq.gather(-1, best).sqrt())
    quaternion = torch.nn.functional.normalize(quaternion, dim=-1)
    return torch.where(quaternion[..., :1] < 0, -quaternion, quaternion)


def axis_angle_to_quaternion(axis_angle: torch.Tensor) -> torch.Tensor:
    """Convert rotation vectors (..., 3) in radians to unit (w, x, y, z) quaternions (..., 4)."""
    _check_last_dims(axis_angle, "axis_angle", (3,))
    angle = torch.linalg.vector_norm(axis_angle, dim=-1, keepdim=True)
    half = 0.5 * angle
    small = angle < _SMALL_ANGLE
    safe_angle = torch.where(small, torch.ones_like(angle), angle)
    # sin(angle / 2) / angle, with its Taylor series 1/2 - angle^2/48 near zero.
    sin_half_over_angle = torch.where(small, 0.5 - angle * angle / 48.0, torch.sin(half) / safe_angle)
    return torch.cat((torch.cos(half), axis_angle * sin_half_over_angle), dim=-1)


def quaternion_to_axis_angle(quaternion: torch.Tensor) -> torch.Tensor:
    """Convert (w, x, y, z) quaternions (..., 4) to rotation vectors (..., 3) with angle in [0, pi]."""
    _check_last_dims(quaternion, "quaternion", (4,))
    q = torch.nn.functional.normalize(quaternion, dim=-1)
    q = torch.where(q[..., :1] < 0, -q, q)
    vector = q[..., 1:]
    sin_half = torch.linalg.vector_norm(vector, dim=-1, keepdim=True)
    half = torch.atan2(sin_half, q[..., :1])
    angle = 2.0 * half
    small = sin_half < _SMALL_ANGLE
    safe_sin = torch.where(small, torch.ones_like(sin_half), sin_half)
    # angle / sin(angle / 2), with its Taylor series 2 + angle^2/12 near zero.
    scale = torch.where(small, 2.0 + angle * angle / 12.0, angle / safe_sin)
    return vector * scale


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """Convert rotation vectors (..., 3) in radians to rotation matrices (..., 3, 3)."""
    return quaternion_to_matrix(axis_angle_to_quaternion(axis_angle))


def matrix_to_axis_angle(matrix: torch.Tensor) -> torch.Tensor:
    """Convert rotation matrices (..., 3, 3) to rotation vectors (..., 3) with angle in [0, pi]."""
    return quaternion_to_axis_angle(matrix_to_quaternion(matrix))
