import pytest
import torch

from dpa_edge.model import representation as rep
from dpa_edge.model.rotations import axis_angle_to_matrix, matrix_to_rotation_6d
from dpa_edge.model.skeleton import SMPL_OFFSETS, forward_kinematics


def _motion(frames, joints, seed=0):
    generator = torch.Generator().manual_seed(seed)
    local = axis_angle_to_matrix(0.6 * torch.randn(frames, joints, 3, generator=generator, dtype=torch.float64))
    root = torch.randn(frames, 3, generator=generator, dtype=torch.float64)
    return local, root


def test_layout_constants():
    assert rep.feature_dim(24) == 151 and rep.feature_dim(22) == 139
    assert rep.num_joints_from_features(151) == 24 and rep.num_joints_from_features(139) == 22
    assert rep.ROOT_CHANNELS == (4, 5, 6) and rep.CONTACT_JOINTS == (7, 8, 10, 11) and rep.FPS == 30
    with pytest.raises(ValueError, match="4 \\+ 3 \\+ 6 \\* joints .* got 150"):
        rep.num_joints_from_features(150)


@pytest.mark.parametrize("joints", [22, 24])
def test_feature_round_trip(joints):
    local, root = _motion(9, joints)
    features = rep.motion_to_features(local, root)
    assert features.shape == (9, rep.feature_dim(joints))
    torch.testing.assert_close(features[:, 4:7], root)
    torch.testing.assert_close(features[:, 7:13], matrix_to_rotation_6d(local[:, 0]))
    back_local, back_root = rep.features_to_motion(features)
    torch.testing.assert_close(back_local, local)
    torch.testing.assert_close(back_root, root)
    torch.testing.assert_close(rep.features_to_positions(features), forward_kinematics(local, root))
    contacts, split_root, rot6d = rep.split_features(features)
    assert contacts.shape == (9, 4) and split_root.shape == (9, 3) and rot6d.shape == (9, joints, 6)


def test_batched_features_match_per_item():
    local, root = _motion(6, 24)
    batch_local, batch_root = torch.stack((local, local.flip(0))), torch.stack((root, root.flip(0)))
    features = rep.motion_to_features(batch_local, batch_root)
    torch.testing.assert_close(features[0], rep.motion_to_features(local, root))
    torch.testing.assert_close(features[1], rep.motion_to_features(local.flip(0), root.flip(0)))


def test_contacts_on_a_walking_foot():
    # one foot joint walks: stance (still), swing (0.05 per frame), stance; the others never move
    steps = torch.tensor([0, 0, 0, 0.05, 0.05, 0.05, 0, 0, 0.009, 0.011], dtype=torch.float64)
    positions = torch.zeros(len(steps) + 1, 24, 3, dtype=torch.float64)
    positions[1:, 7, 0] = steps.cumsum(0)  # lankle moves along x by `steps`
    contacts = rep.contact_labels(positions)
    expected_left = torch.tensor([1, 1, 1, 0, 0, 0, 1, 1, 1, 0, 1], dtype=torch.float64)  # last frame: 1
    torch.testing.assert_close(contacts[:, 0], expected_left)
    assert (contacts[:, 1:] == 1).all()


def test_contacts_from_motion_follow_the_root():
    frames = 5
    local = torch.eye(3, dtype=torch.float64).expand(frames, 24, 3, 3)
    walking = torch.zeros(frames, 3, dtype=torch.float64)
    walking[:, 0] = 0.02 * torch.arange(frames)  # 0.6 m/s: faster than the threshold
    contacts = rep.motion_to_features(local, walking)[:, :4]
    torch.testing.assert_close(contacts, torch.tensor([[0.0] * 4] * 4 + [[1.0] * 4], dtype=torch.float64))
    standing = rep.motion_to_features(local, torch.zeros(frames, 3, dtype=torch.float64))[:, :4]
    assert (standing == 1).all()


def test_rest_pose_positions():
    features = torch.zeros(1, rep.feature_dim(22))
    features[:, 7:] = torch.tensor([1.0, 0, 0, 0, 1, 0]).repeat(22)
    positions = rep.features_to_positions(features)
    torch.testing.assert_close(positions[0, 4], torch.tensor(SMPL_OFFSETS[1]) + torch.tensor(SMPL_OFFSETS[4]))


def _data(seed=0):
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(4, 10, 5, generator=generator, dtype=torch.float64) * torch.tensor([1.0, 3, 0.1, 10, 1])
    x[..., 4] = 2.5  # a constant channel
    return x


def test_normalizer_fits_edge_statistics_and_inverts():
    x = _data()
    norm = rep.MinMaxNormalizer.fit(x)
    flat = x.reshape(-1, 5)
    torch.testing.assert_close(norm.data_min, flat.min(0).values)
    torch.testing.assert_close(norm.scale[:4], 2.0 / (flat.max(0).values - flat.min(0).values)[:4])
    assert norm.scale[4] == 2.0  # a zero range counts as 1
    y = norm.normalize(x)
    torch.testing.assert_close(y, (x * norm.scale + norm.offset).clamp(-1, 1))
    assert y.min() >= -1 and y.max() <= 1
    torch.testing.assert_close(y.reshape(-1, 5)[:, :4].min(0).values, -torch.ones(4, dtype=torch.float64))
    torch.testing.assert_close(y.reshape(-1, 5)[:, :4].max(0).values, torch.ones(4, dtype=torch.float64))
    torch.testing.assert_close(norm.unnormalize(y), x)


def test_normalizer_clips_both_ways():
    x = _data()
    norm = rep.MinMaxNormalizer.fit(x)
    beyond = norm.data_max + 7.0
    torch.testing.assert_close(norm.normalize(beyond), torch.tensor([1.0, 1, 1, 1, 1], dtype=torch.float64))
    torch.testing.assert_close(norm.unnormalize(torch.full((5,), 3.0, dtype=torch.float64))[:4], norm.data_max[:4])
    unclipped = rep.MinMaxNormalizer.fit(x, clip=False)
    assert unclipped.normalize(beyond)[0] > 1


def test_normalizer_save_load_and_errors(tmp_path):
    norm = rep.MinMaxNormalizer.fit(_data().float())
    path = norm.save_pretrained(tmp_path)
    assert path.name == "normalizer.safetensors"
    loaded = rep.MinMaxNormalizer.from_pretrained(tmp_path)
    for name in ("scale", "offset", "data_min", "data_max"):
        torch.testing.assert_close(getattr(loaded, name), getattr(norm, name), rtol=0, atol=0)
    assert loaded.feature_range == (-1.0, 1.0) and loaded.clip is True
    with pytest.raises(ValueError, match=r"`x` must be \(\.\.\., 5\), got \(2, 4\)"):
        norm.normalize(torch.zeros(2, 4))
    with pytest.raises(FileNotFoundError, match="no normaliser"):
        rep.MinMaxNormalizer.from_pretrained(tmp_path / "missing")


def _walk(batch=3, frames=12, joints=22, seed=0):
    """Feature windows whose horizontal root walks anywhere (random start, random steps)."""
    generator = torch.Generator().manual_seed(seed)
    x = torch.rand(batch, frames, rep.feature_dim(joints), generator=generator, dtype=torch.float64)
    start = 20 * torch.randn(batch, 1, 2, generator=generator, dtype=torch.float64)
    x[..., 4:6] = start + 0.05 * torch.randn(batch, frames, 2, generator=generator, dtype=torch.float64).cumsum(1)
    return x


def test_root_velocity_round_trip_moves_the_start_to_the_origin():
    x = _walk()
    v = rep.root_positions_to_velocity(x)
    torch.testing.assert_close(v[:, :-1, 4:6], x[:, 1:, 4:6] - x[:, :-1, 4:6])
    torch.testing.assert_close(v[:, -1, 4:6], v[:, -2, 4:6])
    torch.testing.assert_close(v[..., 6:], x[..., 6:], rtol=0, atol=0)  # height, contacts, rotations as they are
    back = rep.root_velocity_to_positions(v)
    torch.testing.assert_close(back[..., 4:6], x[..., 4:6] - x[:, :1, 4:6])
    # A shifted copy of a window has the same velocities: the model's space is translation-free.
    shifted = x.clone()
    shifted[..., 4:6] += torch.tensor([3.0, -7.0], dtype=x.dtype)
    torch.testing.assert_close(rep.root_positions_to_velocity(shifted), v)
    with pytest.raises(ValueError, match="frames >= 2"):
        rep.root_positions_to_velocity(x[:, :1])


def test_root_velocity_normalizer_spans_the_steps_and_saves_its_mode(tmp_path):
    x = _walk(batch=8, frames=30).float()
    absolute = rep.MinMaxNormalizer.fit(x)
    velocity = rep.MinMaxNormalizer.fit(x, root_velocity=True)
    assert velocity.root_velocity and not absolute.root_velocity
    # The root's range is a step's (about 0.2 here) instead of the whole area's (tens of metres).
    assert (velocity.data_max[4:6] - velocity.data_min[4:6]).max() < 0.5
    assert (absolute.data_max[4:6] - absolute.data_min[4:6]).min() > 5
    restored = velocity.unnormalize(velocity.normalize(x))
    expected = x.clone()
    expected[..., 4:6] -= x[:, :1, 4:6]
    torch.testing.assert_close(restored, expected, atol=1e-5, rtol=0)
    velocity.save_pretrained(tmp_path)
    assert rep.MinMaxNormalizer.from_pretrained(tmp_path).root_velocity is True
    assert rep.sampler_root_channels(velocity) == () and rep.sampler_root_channels(absolute) == rep.ROOT_CHANNELS


def _features(frames=8, joints=22, seed=0):
    local, root = _motion(frames, joints, seed)
    return rep.motion_to_features(local, root).float()


def test_rotation_projection_makes_proper_rotations_and_keeps_real_features():
    data = torch.stack([_features(seed=s) for s in range(3)])
    norm = rep.MinMaxNormalizer.fit(data)
    project = rep.rotation_projection(norm)
    real = norm.normalize(data)
    torch.testing.assert_close(project(real), real, rtol=0, atol=1e-5)  # already proper rotations: unchanged
    noisy = real + 0.3 * torch.randn(real.shape, generator=torch.Generator().manual_seed(1))
    out = project(noisy)
    start = rep.NUM_CONTACTS + len(rep.ROOT_CHANNELS)
    assert torch.equal(out[..., :start], noisy[..., :start])  # contacts and root untouched
    _, _, d6 = rep.split_features(norm.unnormalize(out))
    rows = d6.unflatten(-1, (2, 3))
    inside = (out[..., start:].abs() < 1 - 1e-6).unflatten(-1, (-1, 6)).all(-1)  # not clipped to the range
    assert inside.float().mean() > 0.5
    torch.testing.assert_close(rows.norm(dim=-1)[inside], torch.ones_like(rows.norm(dim=-1)[inside]), atol=1e-4,
                               rtol=0)
    torch.testing.assert_close((rows[..., 0, :] * rows[..., 1, :]).sum(-1)[inside],
                               torch.zeros_like(rows[..., 0, 0][inside]), atol=1e-4, rtol=0)
    _, _, before = rep.split_features(norm.unnormalize(noisy))
    assert (before.unflatten(-1, (2, 3)).norm(dim=-1) - 1).abs().max() > 0.1  # there was something to project
    again = project(out)[..., start:].unflatten(-1, (-1, 6))  # idempotent where the range did not clip
    torch.testing.assert_close(again[inside], out[..., start:].unflatten(-1, (-1, 6))[inside], rtol=0, atol=1e-5)
