"""Tests for dpa_edge.evaluate: protocol geometry, GT draws, transition and seam metrics, compare end to end."""

import json
import math

import numpy as np
import pytest
import torch

from dpa_edge import evaluate
from dpa_edge.classifier import MotionClassifier, rise_length, transition_metrics
from dpa_edge.data.windows import WindowSet
from dpa_edge.model import DanceDecoder
from dpa_edge.representation import MinMaxNormalizer, motion_to_features
from dpa_edge.rotations import axis_angle_to_matrix
from dpa_guidance import assemble_segments, slice_windows

L, CLASSES = 8, ("everyday", "dance", "jump")


pytestmark = pytest.mark.usefixtures("one_thread")


def test_assembly_and_reslicing_conserve_frames():
    K, hop = 5, L // 2
    segments = torch.randn(2, K, L, 3)
    for k in range(1, K):  # hard stitching: each head repeats the previous tail
        segments[:, k, :hop] = segments[:, k - 1, hop:]
    sequence = assemble_segments(segments, overlap=hop)
    assert sequence.shape[1] == L + (K - 1) * hop
    windows = slice_windows(sequence, L, hop)
    per_sequence, sequences = evaluate.protocol_counts(1000, K, L, hop, hop)
    assert windows.shape[1] == per_sequence == K and sequences == 200
    assert torch.allclose(windows, segments, atol=1e-6)  # stride L/2 re-slicing gives back the segments
    covered = torch.zeros(sequence.shape[1], dtype=torch.bool)
    for w in range(K):
        covered[w * hop : w * hop + L] = True
    assert covered.all()
    assert evaluate.protocol_counts(7, 3, 10, 0, 5) == (5, 2)  # no overlap: 2K - 1 windows


def test_ground_truth_draws_are_balanced_and_disjoint():
    labels = np.array([0] * 40 + [1] * 5 + [2] * 13)
    reference, second, info = evaluate.ground_truth_draws(labels, ("a", "b", "c"), ["a", "b", "c"], 30, seed=1,
                                                          block=3)
    assert len(reference) == len(second) == 30
    assert [int((labels[reference] == c).sum()) for c in range(3)] == [10, 10, 10]
    assert [int((labels[second] == c).sum()) for c in range(3)] == [10, 10, 10]
    assert not set(reference.tolist()) & set(second.tolist())
    assert info["a"]["with_replacement"] is False and info["b"]["with_replacement"] is True
    again, _, _ = evaluate.ground_truth_draws(labels, ("a", "b", "c"), ["a", "b", "c"], 30, seed=1, block=3)
    assert np.array_equal(reference, again)
    only, _, _ = evaluate.ground_truth_draws(labels, ("a", "b", "c"), ["b", "c"], 5, seed=0)
    assert set(labels[only].tolist()) == {1, 2}
    with pytest.raises(ValueError, match="unknown class 'z'"):
        evaluate.ground_truth_draws(labels, ("a", "b", "c"), ["z"], 4)


def test_rise_length_of_a_ramp_a_step_and_a_flat_curve():
    ramp = np.concatenate([np.zeros(10), np.linspace(0, 1, 41), np.ones(10)])
    assert rise_length(ramp) == pytest.approx(0.8 * 40)
    step = np.concatenate([np.zeros(30), np.ones(30)])
    assert rise_length(step) < 1.0
    assert math.isnan(rise_length(np.full(20, 0.3)))
    assert rise_length(ramp, centres=np.arange(61) * 2.0) == pytest.approx(0.8 * 80)


def test_transition_metrics_monotonicity_and_start_end():
    ramp = np.linspace(0.0, 1.0, 21)
    bumpy = ramp.copy()
    bumpy[10] = 0.1  # 0.35 below the running maximum (0.45)
    curves = np.stack([ramp, ramp])
    scores = transition_metrics(curves, np.array([0.9, 0.7]), np.arange(21.0), tolerance=0.1)
    assert scores["monotone"] and scores["max_drop"] == 0.0
    assert scores["source_prob_start"] == pytest.approx(0.8)
    assert scores["target_prob_end"] == 1.0 and scores["transition_rate"] == 1.0
    assert scores["rise_frames"] == pytest.approx(16.0)
    bumpy_scores = transition_metrics(np.stack([bumpy]), np.array([1.0]), np.arange(21.0))
    assert not bumpy_scores["monotone"] and bumpy_scores["max_drop"] == pytest.approx(0.35)


def test_seam_metric_zero_when_seamless_and_large_for_a_jump():
    K, hop = 4, L // 2
    seams = evaluate.seam_frames(K, L, hop)
    assert seams == [8, 12, 16]
    frames = L + (K - 1) * hop
    steady = np.zeros((2, frames, 3, 3))
    steady[..., 0] = 0.01 * np.arange(frames)[None, :, None]  # constant velocity
    data = np.abs(np.random.default_rng(0).normal(size=500)) + 0.1
    scores = evaluate.seam_metrics(steady, seams, data, fps=30)
    assert scores["seam_jump"] == pytest.approx(0.0, abs=1e-9) and scores["seam_percentile"] == 0.0
    jumped = steady.copy()
    for b in seams:
        jumped[:, b:] += 0.5  # a position jump between frames b-1 and b
    scores = evaluate.seam_metrics(jumped, seams, data, fps=30)
    assert scores["seam_percentile"] == 100.0 and scores["seam_jump"] > 100 * scores["data_jump"]
    assert evaluate.velocity_jumps(steady, 30).shape == (2, frames - 2)


def test_transition_pairs_and_guidance_choices():
    assert evaluate.transition_pairs(CLASSES) == [("everyday", "dance"), ("everyday", "jump")]
    assert evaluate.transition_pairs(CLASSES, "dance", ["jump"]) == [("dance", "jump")]
    with pytest.raises(ValueError, match="unknown source class 'walk'; the model has"):
        evaluate.transition_pairs(CLASSES, "walk")
    with pytest.raises(ValueError, match="`targets`"):
        evaluate.transition_pairs(CLASSES, targets=["everyday"])
    adam = evaluate.make_guidance("mdpa-adam", 2.0)
    assert adam.config.solver == "adam" and evaluate.make_guidance("mdpa").config.trust_region == 0.1
    assert evaluate.make_guidance("sine").config.schedule == "sine"
    with pytest.raises(ValueError, match="unknown method 'cosine'"):
        evaluate.make_guidance("cosine")
    with pytest.raises(ValueError, match="`frame_time`"):
        evaluate.CompareConfig(frame_time="120")


def toy_windows(per_class: int = 8) -> WindowSet:
    generator = torch.Generator().manual_seed(0)
    labels = torch.arange(len(CLASSES)).repeat_interleave(per_class)
    angles = 0.3 * torch.randn(len(labels), L, 22, 3, generator=generator) * (labels[:, None, None, None] + 1) / 3
    roots = torch.zeros(len(labels), L, 3)
    roots[..., 2] = 0.9
    roots[..., 0] = 0.03 * labels[:, None] * torch.arange(L)
    names = tuple(f"clip{int(c)}" for c in labels)
    return WindowSet(axis_angle_to_matrix(angles), roots, labels, CLASSES, names)


@pytest.fixture(scope="module")
def tiny_run():
    torch.manual_seed(0)
    model = DanceDecoder(nfeats=139, seq_len=L, latent_dim=16, ff_size=32, num_layers=1, num_heads=2,
                         cond_feature_dim=None, num_classes=len(CLASSES)).eval()
    windows = toy_windows()
    normalizer = MinMaxNormalizer.fit(motion_to_features(windows.local_rotations, windows.root_positions))
    classifier = MotionClassifier(classes=CLASSES, hidden=4, window=4).eval()
    config = evaluate.CompareConfig(num_clips=6, num_segments=3, num_inference_steps=2, batch_size=2,
                                    mdpa={"lam": 1.0, "energy_weighting": "ddim", "trust_region": 0.2, "init": "ramp"})
    return evaluate.compare(model, normalizer, CLASSES, windows, classifier, config)


def test_compare_end_to_end_writes_every_method(tiny_run, tmp_path):
    results = tiny_run
    assert set(results["methods"]) == {"linear", "sigmoid", "sine", "mdpa", "mdpa-adam"}
    for scores in [results["ground_truth"], *results["methods"].values()]:
        for key in ("fid_k", "fid_m", "div_k", "div_m", "accel_mean", "jerk_var"):
            assert np.isfinite(scores[key])
        assert scores["num_gt"] == 6
    for scores in results["methods"].values():
        assert scores["num_generated"] == 6
        assert len(scores["energy_per_step"]) == 2 and np.asarray(scores["weights_per_step"]).shape == (2, 3)
        assert {"seam_percentile", "target_prob_end", "rise_frames", "gradual", "per_pair"} <= set(scores)
    config = results["config"]
    assert config["num_sequences"] == 2 and config["windows_per_sequence"] == 3
    assert config["pairs"] == ["everyday->dance", "everyday->jump"]
    path = evaluate.write_json(results, tmp_path / "out.json")
    loaded = json.loads(path.read_text())
    assert set(loaded) == {"ground_truth", "methods", "config"}
    assert "FID_k" in evaluate.format_table(results)
    figures = evaluate.plot_figures(results, tmp_path / "plots")
    assert [p.name for p in figures] == ["weights.png", "energy.png", "target_probability.png"]
    assert all(p.stat().st_size > 0 for p in figures)


def test_compare_is_deterministic_and_heuristics_hold_their_weights(tiny_run):
    linear = np.asarray(tiny_run["methods"]["linear"]["weights_per_step"])
    assert np.allclose(linear, np.linspace(0, 1, 3)[None])
    mdpa = np.asarray(tiny_run["methods"]["mdpa"]["weights_per_step"])
    assert mdpa[:, 0].max() == 0.0 and mdpa[:, -1].min() == 1.0


def test_parser_builds_the_config():
    args = evaluate.build_parser().parse_args(["--num-clips", "12", "--segments", "4", "--target", "dance",
                                               "--trust-region", "0", "--methods", "sine", "mdpa"])
    config = evaluate._config_from_args(args)
    assert config.num_clips == 12 and config.num_segments == 4 and config.targets == ("dance",)
    assert config.mdpa["trust_region"] is None and config.methods == ("sine", "mdpa")


def test_gradualness_compares_rise_lengths_on_common_pairs():
    def scores(rises, monotone=True):
        return {"monotone": monotone, "per_pair": {p: {"rise_frames": r} for p, r in rises.items()}}

    linear = scores({"a->b": 20.0, "a->c": 10.0, "a->d": None})
    assert evaluate.gradualness(scores({"a->b": 12.0, "a->c": 6.0, "a->d": 3.0}), linear) == {
        "rise_ratio": pytest.approx(0.6), "gradual": True}
    collapsed = evaluate.gradualness(scores({"a->b": 1.0, "a->c": 1.0}), linear)
    assert collapsed["gradual"] is False and collapsed["rise_ratio"] == pytest.approx(2 / 30)
    assert evaluate.gradualness(scores({"a->b": 20.0, "a->c": 10.0}, monotone=False), linear)["gradual"] is False
    assert math.isnan(evaluate.gradualness(scores({"a->b": None}), linear)["rise_ratio"])
