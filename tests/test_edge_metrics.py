"""Tests for dpa_edge.evaluation.metrics: features on analytic motions, naive cross-checks, FID, diversity, dynamics."""

import numpy as np
import pytest
import torch

from dpa_edge.evaluation import metrics
from dpa_edge.model.skeleton import SMPL_JOINT_NAMES, SMPL_OFFSETS, SMPL_PARENTS

J = {name: index for index, name in enumerate(SMPL_JOINT_NAMES)}
HL = metrics.HUMERUS_LENGTH
# 0-based manual-feature columns, grouped by what drives them
VELOCITY_FEATURES = (0, 1, 4, 5, 9, 10, 11, 12, 13, 21, 22, 31)
FAST_FEATURES = (12, 13, 21, 22, 31)
RELATIVE_MOVE_FEATURES = (0, 1, 4, 5, 9, 10, 11)


def rest_pose() -> np.ndarray:
    """SMPL rest pose (T-pose), Y-up, root at the origin, (24, 3)."""
    pose = np.zeros((24, 3))
    for joint in range(1, 24):
        pose[joint] = pose[SMPL_PARENTS[joint]] + np.asarray(SMPL_OFFSETS[joint])
    return pose


def static_clip(pose: np.ndarray, frames: int = 6) -> np.ndarray:
    return np.repeat(pose[None], frames, axis=0)


def naive_kinetic(positions: np.ndarray, frame_time: float, corrected: bool) -> np.ndarray:
    """Loop-written [h, v, e] per joint, Y-up, window 2, straight from FACTS.md."""
    num_frames, num_joints, _ = positions.shape
    out = []
    for joint in range(num_joints):
        p = positions[:, joint]
        h = v = e = 0.0
        for i in range(1, num_frames):
            velocity, count = np.zeros(3), 0
            for j in range(-2, 3):
                if i + j - 1 >= 0 and i + j < num_frames:
                    velocity += p[i + j] - p[i + j - 1]
                    count += 1
            velocity /= count * frame_time
            h += velocity[0] ** 2 + velocity[2] ** 2
            v += velocity[1] ** 2
            acceleration, count = np.zeros(3), 0
            for j in range(-2, 3):
                m = i + j
                if m - 1 >= 0 and m + 1 < num_frames:
                    v2 = (p[m + 1] - p[m]) / frame_time
                    v1 = (p[m] - p[m - 1]) / frame_time if corrected else p[m] - p[m - 1] / frame_time
                    acceleration += (v2 - v1) / frame_time
                    count += 1
            e += np.linalg.norm(acceleration / count)
        out += [h / (num_frames - 1), v / (num_frames - 1), e / (num_frames - 1)]
    return np.asarray(out)


# kinetic features


@pytest.mark.parametrize("acceleration", metrics.ACCELERATIONS)
def test_kinetic_matches_naive_loops(acceleration: str) -> None:
    positions = np.random.default_rng(0).normal(scale=0.3, size=(17, 5, 3))
    expected = naive_kinetic(positions, 1 / 30, corrected=acceleration == "corrected")
    got = metrics.kinetic_features(positions, frame_time=1 / 30, acceleration=acceleration)
    np.testing.assert_allclose(got, expected, rtol=1e-12)


def test_joint_at_rest_has_zero_kinetic_energy() -> None:
    positions = static_clip(rest_pose())
    corrected = metrics.kinetic_features(positions, acceleration="corrected").reshape(24, 3)
    np.testing.assert_array_equal(corrected, 0.0)
    reference = metrics.kinetic_features(positions).reshape(24, 3)
    np.testing.assert_array_equal(reference[:, :2], 0.0)
    # the reference slip: a(m) = p (1/dt - 1) / dt at rest, zero only at the origin (the root here)
    dt = 1 / 60
    expected_e = np.linalg.norm(rest_pose(), axis=-1) * (1 / dt - 1) / dt
    np.testing.assert_allclose(reference[:, 2], expected_e, rtol=1e-12)


def test_constant_velocity() -> None:
    dt, c = 1 / 60, np.array([0.3, -0.4, 1.2])
    positions = (np.arange(6)[:, None, None] * dt) * c  # one joint starting at the origin
    h, v, e = metrics.kinetic_features(positions, acceleration="corrected")
    assert h == pytest.approx(c[0] ** 2 + c[2] ** 2, rel=1e-12)
    assert v == pytest.approx(c[1] ** 2, rel=1e-12)
    assert e == pytest.approx(0.0, abs=1e-9)
    # reference slip by hand: a(m) = c m (1 - dt) / dt, m = 1..4; window means over i = 1..5 are
    # 2, 2.5, 2.5, 3, 3.5, so e = 2.7 |c| (1 - dt) / dt
    _, _, e_reference = metrics.kinetic_features(positions)
    assert e_reference == pytest.approx(2.7 * np.linalg.norm(c) * (1 - dt) / dt, rel=1e-12)


def test_kinetic_up_axis_and_layout() -> None:
    positions = np.random.default_rng(1).normal(size=(9, 3, 3))
    z_up = positions[..., [0, 2, 1]]  # swap y and z
    np.testing.assert_allclose(
        metrics.kinetic_features(z_up, up_axis="z").reshape(3, 3)[:, :2],
        metrics.kinetic_features(positions).reshape(3, 3)[:, :2],
    )
    assert metrics.kinetic_features(positions[:, :1]).shape == (3,)


def test_kinetic_accepts_torch() -> None:
    positions = np.random.default_rng(2).normal(size=(8, 24, 3))
    np.testing.assert_allclose(
        metrics.kinetic_features(torch.from_numpy(positions).float()),
        metrics.kinetic_features(positions.astype(np.float32)),
    )


# manual features


def naive_manual(positions: np.ndarray) -> dict[int, float]:
    """A few features (0-based columns) written per frame from FACTS.md."""
    p = positions
    out: dict[int, list[bool]] = {0: [], 4: [], 14: [], 16: [], 29: [], 31: []}
    for f in range(1, len(p)):
        now, before = p[f], p[f - 1]
        neck, rhip, lhip, rwrist = now[J["neck"]], now[J["rhip"]], now[J["lhip"]], now[J["rwrist"]]
        normal = np.cross(lhip - neck, rhip - neck)
        vel = (rwrist - neck) - (before[J["rwrist"]] - before[J["neck"]])
        out[0].append(vel @ normal / np.linalg.norm(normal) * 120 > 1.8 * HL)
        belly, chest = now[J["belly"]], now[J["chest"]]
        vel = (chest - belly) - (before[J["chest"]] - before[J["belly"]])
        out[4].append(vel @ (chest - belly) / np.linalg.norm(chest - belly) * 120 > 1.8 * HL)
        root, ltoes, rankle = now[J["root"]], now[J["ltoes"]], now[J["rankle"]]
        normal = np.cross(ltoes - root, lhip - root)
        out[14].append(normal @ (rankle - root) / np.linalg.norm(normal) > 0.38 * HL)
        y_min = now[:, 1].min()
        out[16].append(rankle[1] - y_min > 1.2 * HL)
        out[29].append(-(rwrist[1] - y_min) > -1.2 * HL)
        out[31].append(np.linalg.norm(root - before[J["root"]]) * 120 > 2.3 * HL)
    return {column: float(np.mean(values)) for column, values in out.items()}


@pytest.mark.parametrize("motion", ["random_walk", "random_poses"])
def test_manual_matches_naive_loops(motion: str) -> None:
    rng = np.random.default_rng(3)
    if motion == "random_walk":  # smooth: velocity features vary
        positions = rest_pose() + rng.normal(scale=0.015, size=(30, 24, 3)).cumsum(axis=0)
    else:  # independent poses: pose features vary
        positions = rng.uniform(-0.6, 0.6, size=(30, 24, 3))
    got = metrics.manual_features(positions)
    assert got.shape == (32,)
    for column, expected in naive_manual(positions).items():
        assert got[column] == pytest.approx(expected), column


def test_manual_rest_pose() -> None:
    features = metrics.manual_features(static_clip(rest_pose()))
    np.testing.assert_array_equal(features[list(VELOCITY_FEATURES)], 0.0)
    assert features[2] == features[3] == 0.0  # wrists not above the neck
    assert features[6] == features[7] == 0.0  # elbows straight (~180 degrees)
    assert features[23] == features[24] == 1.0  # arms out from the trunk
    assert features[28] == 0.0  # trunk upright, not horizontal


def test_manual_raised_right_hand() -> None:
    pose = rest_pose()
    pose[J["relbow"]] = pose[J["rshoulder"]] + [0.0, 0.26, 0.0]
    pose[J["rwrist"]] = pose[J["relbow"]] + [0.0, 0.25, 0.0]
    pose[J["rhand"]] = pose[J["rwrist"]] + [0.0, 0.09, 0.0]
    features = metrics.manual_features(static_clip(pose))
    assert features[2] == 1.0 and features[3] == 0.0  # right wrist above the neck, left not
    assert features[6] == 0.0  # right elbow still straight
    assert features[23] == 1.0  # right upper arm away from the trunk (~180 degrees from root - neck)


def test_manual_arms_down() -> None:
    pose = rest_pose()
    for side in "lr":
        pose[J[f"{side}elbow"]] = pose[J[f"{side}shoulder"]] + [0.0, -0.26, 0.0]
        pose[J[f"{side}wrist"]] = pose[J[f"{side}elbow"]] + [0.0, -0.25, 0.0]
    features = metrics.manual_features(static_clip(pose))
    assert features[23] == features[24] == 0.0  # upper arms along the trunk
    assert features[29] == features[30] == 0.0  # wrists well above the floor


def test_manual_bent_elbow_and_fraction_of_frames() -> None:
    bent = rest_pose()
    bent[J["rwrist"]] = bent[J["relbow"]] + [0.0, 0.25, 0.0]  # forearm up: 90 degrees at the elbow
    clip = np.stack([rest_pose()] * 3 + [bent] * 2)  # frames 1..4 scored: bent in 2 of them
    features = metrics.manual_features(clip)
    assert features[6] == 0.5 and features[7] == 0.0


def test_manual_translation_only_triggers_fast_features() -> None:
    clip = static_clip(rest_pose()) + (np.arange(6) * 0.01)[:, None, None] * np.array([1.0, 0.0, 0.0])
    features = metrics.manual_features(clip)
    np.testing.assert_array_equal(features[list(FAST_FEATURES)], 1.0)
    np.testing.assert_array_equal(features[list(RELATIVE_MOVE_FEATURES)], 0.0)
    static = metrics.manual_features(static_clip(rest_pose()))
    others = [k for k in range(32) if k not in VELOCITY_FEATURES]
    np.testing.assert_array_equal(features[others], static[others])


def test_manual_move_ignores_its_fourth_joint() -> None:
    # feature 5 is move(belly, chest, chest, rwrist): the reference projects the chest's velocity
    clip = static_clip(rest_pose())
    wrist_up = clip.copy()
    wrist_up[:, J["rwrist"], 1] += np.arange(6) * 0.02
    assert metrics.manual_features(wrist_up)[4] == 0.0
    chest_up = clip.copy()
    chest_up[:, J["chest"], 1] += np.arange(6) * 0.02
    assert metrics.manual_features(chest_up)[4] == 1.0


def test_manual_22_joints() -> None:
    rng = np.random.default_rng(4)
    positions = rest_pose() + rng.normal(scale=0.02, size=(12, 24, 3))
    np.testing.assert_array_equal(
        metrics.manual_features(positions[:, :22]), metrics.manual_features(positions)
    )
    kinetic, geometric = metrics.extract_features(positions[:, :22], fps=30)
    assert kinetic.shape == (66,) and geometric.shape == (32,)


# feature sets, conventions


def test_extract_features_aist_equals_parts() -> None:
    positions = np.random.default_rng(5).normal(size=(10, 24, 3))
    kinetic, geometric = metrics.extract_features(positions, fps=60)
    np.testing.assert_array_equal(kinetic, metrics.kinetic_features(positions))
    np.testing.assert_array_equal(geometric, metrics.manual_features(positions))


def test_a_batch_has_every_clips_own_features_bit_for_bit() -> None:
    rng = np.random.default_rng(6)  # the manual features run on the whole batch at once: the same as one by one
    clips = np.concatenate([rng.normal(scale=0.3, size=(5, 12, 24, 3)), np.repeat(rest_pose()[None, None], 12, 1)])
    kinetic, geometric = metrics.extract_features(clips, fps=30)
    for clip, k, m in zip(clips, kinetic, geometric):
        one = metrics.extract_features(clip, fps=30)
        np.testing.assert_array_equal(k, one[0])
        np.testing.assert_array_equal(m, one[1])
        np.testing.assert_array_equal(m, metrics.manual_features(clip))


@pytest.mark.parametrize(("num_joints", "dims"), [(24, (240, 345)), (22, (220, 294))])
def test_paper_feature_set(num_joints: int, dims: tuple[int, int]) -> None:
    pose = rest_pose()[:num_joints]
    kinetic, geometric = metrics.extract_features(static_clip(pose), "paper", fps=30)
    assert (kinetic.shape[0], geometric.shape[0]) == dims
    np.testing.assert_allclose(kinetic, 0.0, atol=1e-12)
    np.testing.assert_allclose(geometric[: 3 * (num_joints - 1)], (pose[1:] - pose[0]).reshape(-1))
    assert geometric[3 * (num_joints - 1)] == pytest.approx(np.linalg.norm(pose[1] - pose[0]))
    batch = metrics.extract_features(np.stack([static_clip(pose)] * 3), "paper", fps=30)
    assert batch[0].shape == (3, dims[0]) and batch[1].shape == (3, dims[1])


def test_paper_kinetic_constant_velocity() -> None:
    clip = static_clip(rest_pose()) + (np.arange(6) / 30.0)[:, None, None] * np.array([0.0, 0.0, 2.0])
    kinetic = metrics.extract_features(clip, "paper", fps=30)[0].reshape(24, 10)
    np.testing.assert_allclose(kinetic[:, 0], 2.0)  # mean speed
    np.testing.assert_allclose(kinetic[:, 1:], 0.0, atol=1e-9)


def test_to_feature_frame() -> None:
    positions = np.zeros((2, 2, 3))
    positions[:, 0] = [5.0, 6.0, 7.0]  # root, Z-up
    positions[:, 1] = [6.0, 8.0, 10.0]  # 1, 2, 3 from the root
    out = metrics.to_feature_frame(torch.from_numpy(positions))
    np.testing.assert_allclose(out[:, 0], 0.0)
    np.testing.assert_allclose(out[:, 1], [[1.0, 3.0, -2.0]] * 2)
    np.testing.assert_allclose(metrics.to_feature_frame(positions, up="y")[:, 1], [[1.0, 2.0, 3.0]] * 2)
    assert metrics.to_feature_frame(np.stack([positions] * 4)).shape == (4, 2, 2, 3)


# FID, diversity


def test_fid_with_itself_and_mean_shift() -> None:
    gt = np.random.default_rng(6).normal(size=(400, 6))
    assert abs(metrics.fid(gt, gt)) < 1e-8
    std = gt[:, 0].std()
    previous = 0.0
    for shift in (0.25, 0.5, 1.0):
        pred = gt + np.array([shift, 0, 0, 0, 0, 0])
        value = metrics.fid(gt, pred)
        assert value == pytest.approx((shift / std) ** 2, rel=1e-6)
        assert value > previous
        previous = value


def test_fid_matches_closed_form_and_torch() -> None:
    rng = np.random.default_rng(7)
    gt, pred = rng.normal(size=(300, 3)), rng.normal(loc=0.5, scale=2.0, size=(200, 3))
    mean, std = gt.mean(0), gt.std(0) + 1e-10
    a, b = (pred - mean) / std, (gt - mean) / std
    sa, sb = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    root_b = _psd_sqrt(sb)
    # tr sqrtm(Sa Sb) = tr sqrtm(Sb^1/2 Sa Sb^1/2), a symmetric PSD square root
    trace_root = np.trace(_psd_sqrt(root_b @ sa @ root_b))
    expected = np.sum((a.mean(0) - b.mean(0)) ** 2) + np.trace(sa + sb) - 2 * trace_root
    assert metrics.fid(gt, pred) == pytest.approx(expected, rel=1e-8)
    assert metrics.fid(torch.from_numpy(gt), torch.from_numpy(pred)) == pytest.approx(expected, rel=1e-8)


def _psd_sqrt(matrix: np.ndarray) -> np.ndarray:
    values, vectors = np.linalg.eigh(matrix)
    return (vectors * np.sqrt(np.clip(values, 0, None))) @ vectors.T


def test_diversity() -> None:
    rng = np.random.default_rng(8)
    reference = rng.normal(size=(50, 4))
    assert metrics.diversity(np.ones((10, 4)), reference) == 0.0
    features = rng.normal(size=(40, 4))
    base = metrics.diversity(features, reference)
    standardised = (features - reference.mean(0)) / (reference.std(0) + 1e-10)
    loops = [np.linalg.norm(standardised[i] - standardised[j]) for i in range(40) for j in range(i + 1, 40)]
    assert base == pytest.approx(np.mean(loops), rel=1e-12)
    assert metrics.diversity(3 * features, reference) == pytest.approx(3 * base, rel=1e-12)
    sampled = metrics.diversity(features, reference, num_pairs=20000, seed=1)
    assert sampled == pytest.approx(base, rel=0.03)
    assert sampled == metrics.diversity(features, reference, num_pairs=20000, seed=1)


# dynamics


def test_acceleration_jerk_stats() -> None:
    fps, t = 30.0, np.arange(10) / 30.0
    accel = np.array([0.0, -3.0, 4.0])  # |a| = 5
    clip = static_clip(rest_pose(), 10) + (0.5 * t**2)[:, None, None] * accel
    stats = metrics.acceleration_jerk_stats([clip, clip[:6]], fps=fps)
    assert stats["accel_mean"] == pytest.approx(5.0, rel=1e-9)
    assert stats["accel_var"] == pytest.approx(0.0, abs=1e-9)
    assert stats["jerk_mean"] == pytest.approx(0.0, abs=1e-5)
    moving = metrics.acceleration_jerk_stats(np.stack([clip, static_clip(rest_pose(), 10)]), fps=fps)
    assert moving["accel_mean"] == pytest.approx(2.5, rel=1e-9)
    assert moving["accel_var"] == pytest.approx(6.25, rel=1e-9)


# bad inputs


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: metrics.kinetic_features(np.zeros((10, 24))), r"\(T, J, 3\)"),
        (lambda: metrics.kinetic_features(np.zeros((2, 24, 3))), "at least 3 frames"),
        (lambda: metrics.kinetic_features(np.full((5, 2, 3), np.nan)), "NaN"),
        (lambda: metrics.kinetic_features(np.zeros((5, 2, 3)), up_axis="x"), r"\('y', 'z'\)"),
        (lambda: metrics.kinetic_features(np.zeros((5, 2, 3)), acceleration="fixed"), "'corrected'"),
        (lambda: metrics.kinetic_features(np.zeros((5, 2, 3)), frame_time=0), "positive"),
        (lambda: metrics.kinetic_features(np.zeros((5, 2, 3)), sliding_window=-1), "sliding_window"),
        (lambda: metrics.manual_features(np.zeros((5, 23, 3))), r"\(22, 24\)"),
        (lambda: metrics.manual_features(np.zeros((1, 24, 3))), "at least 2 frames"),
        (lambda: metrics.extract_features(np.zeros((5, 24, 3)), "edge", fps=30), r"\('aist', 'paper'\)"),
        (lambda: metrics.extract_features(np.zeros((5, 24, 3)), fps=-1), "fps"),
        (lambda: metrics.extract_features(np.zeros((5, 24)), fps=30), r"\(N, T, J, 3\)"),
        (lambda: metrics.to_feature_frame(np.zeros((5, 24, 3)), up="x"), r"\('y', 'z'\)"),
        (lambda: metrics.fid(np.zeros((5, 3)), np.zeros((5, 4))), "same feature width"),
        (lambda: metrics.fid(np.zeros((1, 3)), np.zeros((5, 3))), "N >= 2"),
        (lambda: metrics.fid(np.zeros(5), np.zeros((5, 1))), r"\(N, D\)"),
        (lambda: metrics.diversity(np.zeros((5, 3)), np.zeros((5, 3)), num_pairs=0), "num_pairs"),
        (lambda: metrics.diversity([[np.inf, 0]] * 3, np.zeros((5, 2))), "NaN or infinite"),
        (lambda: metrics.acceleration_jerk_stats([np.zeros((3, 24, 3))], fps=30), "clips\\[0\\]"),
        (lambda: metrics.acceleration_jerk_stats([], fps=30), "at least one clip"),
    ],
)
def test_bad_inputs_raise(call, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        call()


def test_a_fid_of_too_few_samples_is_not_a_number_and_says_why():
    import warnings

    from dpa_edge.evaluation.scoring import defined_fid

    rng = np.random.default_rng(0)
    few, many = rng.normal(size=(6, 32)), rng.normal(size=(200, 32))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no raw scipy "Matrix is singular" warning
        assert np.isfinite(metrics.fid(few, few + 0.1))  # the references' number, meaningless here
        assert np.isnan(defined_fid(few, few + 0.1)) and np.isnan(defined_fid(many, few))
        assert defined_fid(many, many + 0.1) == metrics.fid(many, many + 0.1)
    assert metrics.fid_sample_problem(6, 200, 32) == ("FID needs more samples than its 32 feature dimensions, got 6 "
                                                      "(a covariance of 6 samples is singular)")
    assert metrics.fid_sample_problem(33, 200, 32) is None
