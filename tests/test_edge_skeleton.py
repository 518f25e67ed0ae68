import math

import pytest
import torch

from dpa_edge.model import skeleton as sk
from dpa_edge.model.rotations import (
    axis_angle_to_matrix,
    matrix_to_quaternion,
    quaternion_multiply,
    quaternion_to_matrix,
)


def _identity(*shape, dtype=torch.float64):
    return torch.eye(3, dtype=dtype).expand(*shape, 3, 3).clone()


def _cumulative_offsets(skeleton):
    offsets = skeleton.offsets_tensor(torch.float64)
    positions = [offsets[0] * 0]
    for joint in range(1, skeleton.num_joints):
        positions.append(positions[skeleton.parents[joint]] + offsets[joint])
    return torch.stack(positions)


def test_tables_match_facts():
    assert len(sk.SMPL_JOINT_NAMES) == 24 and len(sk.SMPL_PARENTS) == 24 and len(sk.SMPL_OFFSETS) == 24
    assert sk.SMPL_JOINT_NAMES[7:12] == ("lankle", "rankle", "chest", "ltoes", "rtoes")
    assert sk.SMPL_PARENTS[20] == 18 and sk.SMPL_PARENTS[15] == 12
    assert sk.SMPL_22.num_joints == 22 and sk.SMPL_22.names[-1] == "rwrist"
    assert sk.SMPL_22.offsets == sk.SMPL_24.offsets[:22]


@pytest.mark.parametrize("skeleton", [sk.SMPL_22, sk.SMPL_24], ids=["22", "24"])
def test_rest_pose_gives_cumulative_offsets(skeleton):
    root = torch.tensor([0.3, 0.9, -0.2], dtype=torch.float64)
    positions = sk.forward_kinematics(_identity(skeleton.num_joints), root)
    assert positions.shape == (skeleton.num_joints, 3)
    torch.testing.assert_close(positions, _cumulative_offsets(skeleton) + root)


def test_elbow_bend_moves_wrist():
    elbow, wrist = sk.SMPL_JOINT_NAMES.index("lelbow"), sk.SMPL_JOINT_NAMES.index("lwrist")
    local = _identity(24)
    # +90 degrees about y: the forearm offset (x, y, z) turns to (z, y, -x)
    local[elbow] = axis_angle_to_matrix(torch.tensor([0.0, math.pi / 2, 0.0], dtype=torch.float64))
    rest = sk.forward_kinematics(_identity(24), torch.zeros(3, dtype=torch.float64))
    bent = sk.forward_kinematics(local, torch.zeros(3, dtype=torch.float64))
    ox, oy, oz = sk.SMPL_OFFSETS[wrist]
    torch.testing.assert_close(bent[wrist], rest[elbow] + torch.tensor([oz, oy, -ox], dtype=torch.float64))
    # joints outside the forearm do not move
    moved = (bent - rest).norm(dim=-1) > 1e-9
    assert set(moved.nonzero().flatten().tolist()) == {wrist, sk.SMPL_JOINT_NAMES.index("lhand")}


def test_batched_fk_matches_per_item_and_keeps_dtype():
    generator = torch.Generator().manual_seed(0)
    local = axis_angle_to_matrix(0.5 * torch.randn(2, 5, 22, 3, generator=generator))
    root = torch.randn(2, 5, 3, generator=generator)
    positions = sk.forward_kinematics(local, root)
    assert positions.shape == (2, 5, 22, 3) and positions.dtype == torch.float32
    torch.testing.assert_close(positions[1, 3], sk.forward_kinematics(local[1, 3], root[1, 3]))
    # bone lengths are kept whatever the rotations
    for joint in range(1, 22):
        bone = positions[..., joint, :] - positions[..., sk.SMPL_PARENTS[joint], :]
        length = torch.tensor(sk.SMPL_OFFSETS[joint]).norm()
        torch.testing.assert_close(bone.norm(dim=-1), length.expand(2, 5))


def test_unsupported_joint_count_is_refused():
    with pytest.raises(ValueError, match=r"23 joints: expected one of \[22, 24\]"):
        sk.forward_kinematics(_identity(23), torch.zeros(3, dtype=torch.float64))
    with pytest.raises(ValueError, match="`root_positions`"):
        sk.forward_kinematics(_identity(4, 24), torch.zeros(3, 3, dtype=torch.float64))
    with pytest.raises(ValueError, match="`skeleton` has 22 joints"):
        sk.forward_kinematics(_identity(24), torch.zeros(3, dtype=torch.float64), skeleton=sk.SMPL_22)


def test_bad_skeleton_is_refused():
    with pytest.raises(ValueError, match="parents before children"):
        sk.Skeleton(("a", "b"), (-1, 1), ((0, 0, 0), (0, 1, 0)))
    with pytest.raises(ValueError, match="one entry per joint"):
        sk.Skeleton(("a", "b"), (-1,), ((0, 0, 0), (0, 1, 0)))


def test_y_up_to_z_up_matches_edge_quaternion_and_turns_the_body():
    generator = torch.Generator().manual_seed(1)
    local = axis_angle_to_matrix(0.7 * torch.randn(6, 24, 3, generator=generator, dtype=torch.float64))
    root = torch.randn(6, 3, generator=generator, dtype=torch.float64)
    z_local, z_root = sk.y_up_to_z_up(local, root)
    # root orientation: q <- [0.7071068, 0.7071068, 0, 0] (x) q; root position (x, y, z) -> (x, -z, y)
    q_edge = torch.tensor(sk.Y_UP_TO_Z_UP_QUATERNION, dtype=torch.float64)
    expected_root = quaternion_to_matrix(quaternion_multiply(q_edge, matrix_to_quaternion(local[:, 0])))
    torch.testing.assert_close(z_local[:, 0], expected_root)
    torch.testing.assert_close(z_local[:, 1:], local[:, 1:])
    torch.testing.assert_close(z_root, torch.stack((root[:, 0], -root[:, 2], root[:, 1]), dim=-1))
    # offsets stay Y-up, so the FK positions are the Y-up ones turned to Z-up (to the quaternion rounding)
    y_positions = sk.forward_kinematics(local, root)
    z_positions = sk.forward_kinematics(z_local, z_root)
    torch.testing.assert_close(z_positions, sk.points_y_up_to_z_up(y_positions), atol=1e-6, rtol=0)
    # and back
    back_local, back_root = sk.z_up_to_y_up(z_local, z_root)
    torch.testing.assert_close(back_local, local)
    torch.testing.assert_close(back_root, root)
    torch.testing.assert_close(sk.points_z_up_to_y_up(z_positions), y_positions, atol=1e-6, rtol=0)
