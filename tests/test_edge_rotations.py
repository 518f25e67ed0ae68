import math

import pytest
import torch

from dpa_edge.model import rotations as rot

DTYPES = (torch.float32, torch.float64)


def _tol(dtype):
    return 1e-5 if dtype == torch.float32 else 1e-10


def _random_quaternions(shape, dtype, seed=0):
    generator = torch.Generator().manual_seed(seed)
    q = torch.randn(*shape, 4, generator=generator, dtype=torch.float64)
    return rot.quaternion_normalize(q).to(dtype)


def _is_rotation(matrix, tol):
    eye = torch.eye(3, dtype=matrix.dtype).expand_as(matrix)
    orthonormal = torch.allclose(matrix @ matrix.transpose(-1, -2), eye, atol=tol)
    return orthonormal and torch.allclose(torch.linalg.det(matrix), torch.ones(()).to(matrix), atol=tol)


@pytest.mark.parametrize("dtype", DTYPES)
def test_6d_round_trip_keeps_matrix(dtype):
    matrix = rot.quaternion_to_matrix(_random_quaternions((5, 7), dtype))
    d6 = rot.matrix_to_rotation_6d(matrix)
    assert d6.shape == (5, 7, 6) and d6.dtype == dtype
    torch.testing.assert_close(d6[..., :3], matrix[..., 0, :])
    torch.testing.assert_close(d6[..., 3:], matrix[..., 1, :])
    torch.testing.assert_close(rot.rotation_6d_to_matrix(d6), matrix, atol=_tol(dtype), rtol=0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_6d_is_invariant_to_row_scale_and_row1_component(dtype):
    generator = torch.Generator().manual_seed(1)
    d6 = torch.randn(64, 6, generator=generator, dtype=dtype)
    matrix = rot.rotation_6d_to_matrix(d6)
    assert _is_rotation(matrix, 1e-5)
    scale1 = torch.rand(64, 1, generator=generator, dtype=dtype) * 5 + 0.1
    scale2 = torch.rand(64, 1, generator=generator, dtype=dtype) * 5 + 0.1
    shear = torch.randn(64, 1, generator=generator, dtype=dtype)
    row1, row2 = d6[:, :3] * scale1, d6[:, 3:] * scale2
    distorted = torch.cat((row1, row2 + shear * row1), dim=-1)
    torch.testing.assert_close(rot.rotation_6d_to_matrix(distorted), matrix, atol=1e-4, rtol=0)
    # the first row's direction is kept exactly
    torch.testing.assert_close(matrix[:, 0], torch.nn.functional.normalize(d6[:, :3], dim=-1))
    # the projection onto proper rotations' 6D vectors is the matrix's first two rows, bit for bit
    projected = rot.matrix_to_rotation_6d(rot.rotation_6d_to_matrix(distorted))
    assert torch.equal(rot.orthonormalize_6d(distorted), projected)


@pytest.mark.parametrize("dtype", DTYPES)
def test_quaternion_matrix_round_trip_and_sign(dtype):
    q = _random_quaternions((100,), dtype, seed=2)
    back = rot.matrix_to_quaternion(rot.quaternion_to_matrix(q))
    expected = torch.where(q[:, :1] < 0, -q, q)
    torch.testing.assert_close(back, expected, atol=10 * _tol(dtype), rtol=0)
    assert (back[:, 0] >= 0).all()


def test_matrix_to_quaternion_handles_half_turns():
    # 180-degree turns about each axis: w = 0, where the trace formula alone is singular.
    for axis in range(3):
        aa = torch.zeros(3, dtype=torch.float64)
        aa[axis] = math.pi
        matrix = rot.axis_angle_to_matrix(aa)
        q = rot.matrix_to_quaternion(matrix)
        torch.testing.assert_close(rot.quaternion_to_matrix(q), matrix, atol=1e-12, rtol=0)
        assert abs(float(q[axis + 1])) == pytest.approx(1.0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_quaternion_multiply_composes_like_matrices(dtype):
    q1 = _random_quaternions((10,), dtype, seed=3)
    q2 = _random_quaternions((10,), dtype, seed=4)
    product = rot.quaternion_to_matrix(rot.quaternion_multiply(q1, q2))
    torch.testing.assert_close(
        product, rot.quaternion_to_matrix(q1) @ rot.quaternion_to_matrix(q2), atol=_tol(dtype), rtol=0
    )


def test_quaternion_to_matrix_normalises_implicitly():
    q = _random_quaternions((4,), torch.float64, seed=5)
    torch.testing.assert_close(rot.quaternion_to_matrix(3.7 * q), rot.quaternion_to_matrix(q))


def test_axis_angle_known_rotation():
    matrix = rot.axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64))
    expected = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    torch.testing.assert_close(matrix, expected, atol=1e-12, rtol=0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_axis_angle_round_trip_including_tiny_angles(dtype):
    generator = torch.Generator().manual_seed(6)
    axes = torch.nn.functional.normalize(torch.randn(40, 3, generator=generator, dtype=dtype), dim=-1)
    angles = torch.cat((torch.linspace(0.0, 3.0, 30, dtype=dtype), torch.logspace(-9, -3, 10, dtype=dtype)))
    aa = axes * angles[:, None]
    torch.testing.assert_close(rot.matrix_to_axis_angle(rot.axis_angle_to_matrix(aa)), aa, atol=1e-4, rtol=0)
    torch.testing.assert_close(rot.quaternion_to_axis_angle(rot.axis_angle_to_quaternion(aa)), aa)


def test_axis_angle_gradient_finite_at_zero():
    aa = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    rot.axis_angle_to_matrix(aa).sum().backward()
    assert torch.isfinite(aa.grad).all()


def test_any_batch_shape():
    matrix = rot.quaternion_to_matrix(_random_quaternions((2, 3, 4), torch.float32))
    assert rot.matrix_to_axis_angle(matrix).shape == (2, 3, 4, 3)
    assert rot.matrix_to_quaternion(matrix).shape == (2, 3, 4, 4)
    assert rot.rotation_6d_to_matrix(rot.matrix_to_rotation_6d(matrix)).shape == (2, 3, 4, 3, 3)


def test_wrong_shapes_are_refused():
    with pytest.raises(ValueError, match=r"`matrix` must have shape \(\.\.\., 3, 3\)"):
        rot.matrix_to_rotation_6d(torch.zeros(3, 4))
    with pytest.raises(ValueError, match="`d6`"):
        rot.rotation_6d_to_matrix(torch.zeros(5))
    with pytest.raises(ValueError, match="`quaternion`"):
        rot.quaternion_to_matrix(torch.zeros(3))
    with pytest.raises(TypeError, match="torch.Tensor"):
        rot.axis_angle_to_matrix([0.0, 0.0, 1.0])
