"""Tests for the seam-shape metrics: FlowMDM's transition jerk (PJ, AUJ), the root-relative seam/interior
acceleration ratio, the acceleration profile, the seam figure and their place in `compare`."""

import json
import math

import numpy as np
import pytest
import torch
from edge_helpers import tiny_compare_inputs

from dpa_edge.data.windows import WindowSet
from dpa_edge.evaluation import compare as evaluate
from dpa_edge.evaluation import protocol, report
from dpa_edge.evaluation.classifier import window_positions
from dpa_edge.model.rotations import axis_angle_to_matrix

pytestmark = pytest.mark.usefixtures("one_thread")

FPS = 30.0


def still(sequences: int = 1, frames: int = 20, joints: int = 2) -> np.ndarray:
    return np.zeros((sequences, frames, joints, 3))


def hand_jerk(positions: np.ndarray) -> np.ndarray:
    """FlowMDM's per-frame jerk written out: p[t+3] - 3 p[t+2] + 3 p[t+1] - p[t], L1 over xyz, max over joints."""
    p = positions
    third = p[:, 3:] - 3 * p[:, 2:-1] + 3 * p[:, 1:-2] - p[:, :-3]
    return np.abs(third).sum(axis=-1).max(axis=-1)


def circling(frames: int = 40, joints: int = 3, omega: float = 0.3, radius: float = 0.2) -> np.ndarray:
    """(1, T, J, 3): a root walking at constant velocity, the other joints circling it uniformly."""
    t = np.arange(frames, dtype=np.float64)
    positions = np.zeros((1, frames, joints, 3))
    positions[0, :, :, 0] = 0.02 * t[:, None]
    for j in range(1, joints):
        phase = omega * t + j
        positions[0, :, j, 0] += radius * np.cos(phase)
        positions[0, :, j, 1] += radius * np.sin(phase)
    return positions


# FlowMDM's transition jerk


def test_jerk_of_a_cubic_is_six_a_per_frame_l1_over_xyz_max_over_joints():
    t = np.arange(20.0)
    positions = still()
    positions[0, :, 0, 0] = 0.5 * t**3  # third difference 6 a = 3
    positions[0, :, 0, 1] = -0.25 * t**3  # 1.5 in y: L1 gives 4.5 (L2 would give 3.354)
    positions[0, :, 1, 2] = 0.125 * t**3  # a second joint at 0.75: the max over joints keeps 4.5
    curve = protocol.jerk_curve(positions, [10], window=10)
    assert curve.shape == (7,)
    assert np.array_equal(curve, np.full(7, 4.5))
    assert protocol.peak_jerk(curve) == 4.5


def test_constant_velocity_has_zero_jerk_and_zero_peak():
    t = np.arange(20.0)
    positions = still(sequences=2)
    positions[..., 0] = 0.25 * t[None, :, None]
    positions[..., 2] = -0.5 * t[None, :, None] + 1.0
    curve = protocol.jerk_curve(positions, [6, 10, 14], window=8)
    assert np.array_equal(curve, np.zeros(5)) and protocol.peak_jerk(curve) == 0.0


def test_a_velocity_step_at_the_boundary_peaks_at_the_boundary_offset():
    window, b = 10, 10
    t = np.arange(20.0)
    kinked = still(sequences=2)
    kinked[0, :, 1, 0] = 0.5 * np.maximum(0.0, t - b)  # velocity 0 -> 0.5 m/frame at frame b
    curve = protocol.jerk_curve(kinked[:1], [b], window)
    start = b - window // 2
    expected = np.zeros(window - 3)
    expected[[b - 2 - start, b - 1 - start]] = 0.5  # the kink at frame c shows at entries c - 2 - s, c - 1 - s
    assert np.array_equal(curve, expected)
    assert protocol.peak_jerk(curve) == 0.5 and int(np.argmax(curve)) == window // 2 - 2
    both = protocol.jerk_curve(kinked, [b], window)  # the second sequence is still: the mean halves the peak
    assert protocol.peak_jerk(both) == 0.25
    assert np.array_equal(protocol.jerk_curve(kinked[:1], [3, b], window), curve)  # frame 3's window is skipped


def test_window_bounds_are_refused_with_a_clear_error():
    positions = still(frames=12)
    with pytest.raises(ValueError, match=r"no boundary's 10-frame window \[b - 5, b \+ 5\) fits in the 12 frames"):
        protocol.jerk_curve(positions, [2, 9], window=10)
    with pytest.raises(ValueError, match="`window` must be >= 4"):
        protocol.jerk_curve(positions, [6], window=3)
    with pytest.raises(ValueError, match=r"`positions` must be \(sequences, frames, joints, 3\)"):
        protocol.jerk_curve(positions[0], [6], window=4)
    with pytest.raises(ValueError, match="fits in the 12 frames"):
        protocol.jerk_level(positions, window=13)
    with pytest.raises(ValueError, match="non-empty 1-D"):
        protocol.peak_jerk(np.zeros(0))


def test_area_under_jerk_is_the_sum_of_absolute_deviations_from_the_level():
    assert protocol.area_under_jerk(np.array([1.0, 2.0, 6.0]), 3.0) == 6.0
    positions = np.cumsum(np.random.default_rng(0).normal(scale=0.01, size=(4, 40, 3, 3)), axis=1)
    curve = protocol.jerk_curve(positions, [10, 20, 30], window=12)
    assert protocol.area_under_jerk(curve, curve.mean()) == pytest.approx(np.abs(curve - curve.mean()).sum())
    assert protocol.area_under_jerk(curve, 0.0) == pytest.approx(curve.sum())  # the jerk is >= 0


def test_jerk_level_is_the_mean_jerk_of_real_windows_at_pseudo_boundaries():
    window = 10
    positions = np.cumsum(np.random.default_rng(1).normal(scale=0.01, size=(3, 3 * window, 4, 3)), axis=1)
    jerk = hand_jerk(positions)
    # disjoint windows [0, 10), [10, 20), [20, 30): 7 jerk values each
    expected = np.concatenate([jerk[:, s : s + window - 3] for s in (0, 10, 20)], axis=1).mean()
    assert protocol.jerk_level(positions, window) == pytest.approx(expected, rel=1e-12)
    # stride 5 adds the windows [5, 15) and [15, 25)
    strided = np.concatenate([jerk[:, s : s + window - 3] for s in (0, 5, 10, 15, 20)], axis=1).mean()
    assert protocol.jerk_level(positions, window, stride=5) == pytest.approx(strided, rel=1e-12)
    level = protocol.jerk_level(positions, window)
    curve = protocol.jerk_curve(positions, [5, 15, 25], window)
    assert protocol.area_under_jerk(curve, level) < 0.5 * protocol.area_under_jerk(curve, 0.0)


# the root-relative seam/interior acceleration ratio


def test_seam_acceleration_ratio_of_smooth_motion_is_one_and_of_kinks_is_large():
    seams = [10, 20, 30]
    smooth = circling(omega=0.1)  # 1.8 m/s^2 everywhere; a 0.05 m/frame velocity step is 45 m/s^2 in one frame
    ratio = protocol.seam_acceleration_ratio(smooth, seams, FPS)
    assert ratio["median"] == pytest.approx(1.0, abs=1e-9) and ratio["ratios"].shape == (1,)
    root_kinked = smooth.copy()  # kinks of the root only: the pose is untouched, so the ratio stays 1
    t = np.arange(smooth.shape[1])
    for b in seams:
        root_kinked[0, :, :, 0] += 0.05 * np.maximum(0, t - b)[:, None]
    assert protocol.seam_acceleration_ratio(root_kinked, seams, FPS)["median"] == pytest.approx(1.0, abs=1e-9)
    kinked = smooth.copy()
    for b in seams:
        kinked[0, :, 1:, 1] += 0.05 * (-1) ** (b // 10) * np.maximum(0, t - b)[:, None]
    sharp = protocol.seam_acceleration_ratio(kinked, seams, FPS)
    assert sharp["median"] > 3.0 and sharp["seam_accel"] > 3.0 * sharp["interior_accel"]
    together = protocol.seam_acceleration_ratio(np.concatenate([smooth, kinked, kinked]), seams, FPS)
    assert together["median"] == pytest.approx(sharp["median"])  # the median over sequences
    assert together["ratios"][0] == pytest.approx(1.0)


def test_seam_acceleration_ratio_values_and_refusals():
    positions = still(frames=12)
    positions[0, :, 1, 0] = 0.25 * np.maximum(0, np.arange(12) - 6)  # one kink at frame 6
    scores = protocol.seam_acceleration_ratio(positions, [6], FPS, radius=1)
    assert scores["seam_accel"] == pytest.approx(0.25 * FPS**2 / 2 / 3)  # one of 2 joints, one of frames 5, 6, 7
    assert scores["interior_accel"] == 0.0 and math.isnan(scores["ratios"][0]) and math.isnan(scores["median"])
    with pytest.raises(ValueError, match="`radius` must be >= 0"):
        protocol.seam_acceleration_ratio(positions, [6], FPS, radius=-1)
    with pytest.raises(ValueError, match="must cover some but not all"):
        protocol.seam_acceleration_ratio(positions, [40], FPS)
    with pytest.raises(ValueError, match="must cover some but not all"):
        protocol.seam_acceleration_ratio(positions, [6], FPS, radius=10)


def test_acceleration_profile_of_uniform_circling():
    omega, radius, joints = 0.3, 0.2, 3
    profile = protocol.acceleration_profile(np.concatenate([circling(), circling()]), FPS)
    assert profile.shape == (38,)
    per_joint = radius * 2 * (1 - math.cos(omega)) * FPS**2  # |second difference| of a uniform circle
    assert np.allclose(profile, per_joint * (joints - 1) / joints, rtol=1e-9)  # the root's own entry is 0


# the seam figure


def test_the_seam_plot_writes_a_png(tmp_path):
    profiles = {"Linear": np.abs(np.sin(np.arange(30.0))), "M-DPA": np.ones(30), "short": np.ones(10)}
    path = report.plot_seam_profile(profiles, [10, 20], FPS, tmp_path / "figs" / "seams.png", reference=0.5)
    assert path == tmp_path / "figs" / "seams.png"
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000
    with pytest.raises(ValueError, match="`profiles` is empty"):
        report.plot_seam_profile({}, [10], FPS, tmp_path / "empty.png")


# in compare

L, CLASSES = 8, ("everyday", "dance", "jump")


def toy_windows(per_class: int = 8) -> WindowSet:
    generator = torch.Generator().manual_seed(3)
    labels = torch.arange(len(CLASSES)).repeat_interleave(per_class)
    angles = 0.2 * torch.randn(len(labels), L, 22, 3, generator=generator)
    roots = torch.zeros(len(labels), L, 3)
    roots[..., 2] = 0.9
    roots[..., 0] = 0.02 * (labels[:, None] + 1) * torch.arange(L)
    return WindowSet(axis_angle_to_matrix(angles), roots, labels, CLASSES, tuple(f"clip{int(c)}" for c in labels))


@pytest.fixture(scope="module")
def seam_run():
    windows = toy_windows()
    model, normalizer, classifier = tiny_compare_inputs(windows)
    config = evaluate.CompareConfig(num_clips=6, num_segments=3, num_inference_steps=2, batch_size=2,
                                    methods=("linear", "mdpa"), continuation=True)
    return windows, evaluate.compare(model, normalizer, CLASSES, windows, classifier, config)


def test_compare_reports_pj_auj_and_the_seam_ratio_for_every_row(seam_run, tmp_path):
    windows, results = seam_run
    config = results["config"]
    assert config["seam_frames"] == [8, 12] and config["jerk_window"] == L and config["gt_pseudo_seam"] == L // 2
    assert math.isfinite(config["jerk_level"]) and config["jerk_level"] > 0
    rows = {"ground_truth": results["ground_truth"], **results["methods"]}
    assert list(rows) == ["ground_truth", "linear", "mdpa", "mdpa-continuation"]
    for name, scores in rows.items():
        for key in ("pj", "auj", "seam_accel_ratio", "seam_accel_ratio_pooled"):
            assert isinstance(scores[key], float) and math.isfinite(scores[key]), (name, key)
        assert scores["pj"] > 0 and scores["auj"] >= 0 and scores["seam_accel_ratio"] > 0
        assert len(scores["accel_profile"]) == (L - 2 if name == "ground_truth" else L + 2 * (L // 2) - 2)
    # the Ground Truth row as documented: its own draw at the pseudo-seam L // 2, against the reference draw's level
    reference, second, _ = evaluate.ground_truth_draws(windows.labels.numpy(), CLASSES, CLASSES, 6)
    positions = window_positions(windows).numpy()
    assert config["jerk_level"] == pytest.approx(protocol.jerk_level(positions[reference], L))
    curve = protocol.jerk_curve(positions[second], [L // 2], L)
    gt = results["ground_truth"]
    assert gt["pj"] == pytest.approx(protocol.peak_jerk(curve))
    assert gt["auj"] == pytest.approx(protocol.area_under_jerk(curve, config["jerk_level"]))
    ratio = protocol.seam_acceleration_ratio(positions[second], [L // 2], 30)
    assert gt["seam_accel_ratio"] == pytest.approx(ratio["median"])
    assert gt["seam_accel_ratio_pooled"] == pytest.approx(ratio["seam_accel"] / ratio["interior_accel"])
    assert {"seam_percentile", "seam_ratio", "pose_seam_ratio", "fid_k"} <= set(results["methods"]["linear"])
    loaded = json.loads(evaluate.write_json(results, tmp_path / "out.json").read_text())
    assert loaded["methods"]["mdpa"]["pj"] == pytest.approx(results["methods"]["mdpa"]["pj"])
    assert loaded["config"]["jerk_level"] == pytest.approx(config["jerk_level"])
    header = evaluate.format_table(results).splitlines()[0]
    assert "| seam/int | PJ | AUJ | seam/int acc |" in header
    figure = report.plot_seams(results, tmp_path / "plots")
    assert figure.name == "seams.png" and figure.stat().st_size > 1000
