"""Tests for the evaluation: protocol geometry, GT draws, transition and seam metrics, compare end to end."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from edge_helpers import tiny_compare_inputs

from dpa_edge.data.windows import WindowSet
from dpa_edge.evaluation import compare as evaluate
from dpa_edge.evaluation.classifier import MotionClassifier
from dpa_edge.evaluation.curves import rise_length, transition_metrics
from dpa_edge.evaluation.generate import make_sampler
from dpa_edge.evaluation.instruments import held_out_accuracy
from dpa_edge.model.network import DanceDecoder
from dpa_edge.model.representation import MinMaxNormalizer, motion_to_features
from dpa_edge.model.rotations import axis_angle_to_matrix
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


def test_share_matched_draw_has_the_class_mix_and_the_reference_halves():
    labels = np.repeat([0, 1, 2], [40, 12, 30])
    indices, info = evaluate.share_matched_draw(labels, ["a", "b", "c"], {"a": 0.7, "b": 0.2, "c": 0.1}, 20)
    assert len(indices) == 20 and np.bincount(labels[indices], minlength=3).tolist() == [14, 4, 2]
    reference, second, _ = evaluate.ground_truth_draws(labels, ["a", "b", "c"], ["a", "b", "c"], 30)
    assert not set(indices) & set(second)  # from the reference halves, never the Ground Truth row's
    assert info["a"] == {"count": 14, "with_replacement": False}
    assert evaluate.share_matched_draw(labels, ["a", "b", "c"], {"b": 1.0}, 20)[1]["b"]["with_replacement"]
    rounded, _ = evaluate.share_matched_draw(labels, ["a", "b", "c"], {"a": 1 / 3, "b": 1 / 3, "c": 1 / 3}, 10)
    assert len(rounded) == 10
    for bad in ({"d": 1.0}, {"a": -0.1, "b": 1.0}, {"a": 0.0}):
        with pytest.raises(ValueError, match="`shares`"):
            evaluate.share_matched_draw(labels, ["a", "b", "c"], bad, 10)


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
    mdpa = evaluate.make_guidance("mdpa").config  # the validation sweep's knobs (sweep_mdpa_crossfade.md)
    assert adam.config.solver == "adam" and (mdpa.trust_region, mdpa.lam, mdpa.stitching) == (0.2, 10.0, "crossfade")
    assert evaluate.make_guidance("sine").config.schedule == "sine"
    with pytest.raises(ValueError, match="unknown method 'cosine'"):
        evaluate.make_guidance("cosine")
    with pytest.raises(ValueError, match="`frame_time`"):
        evaluate.CompareConfig(frame_time="120")
    prior = {**evaluate.DEFAULT_MDPA.as_dict(), "prior_weight": 1.0, "reference_schedule": "sine"}
    guidance = evaluate.make_guidance("mdpa", mdpa=evaluate.CompareConfig(mdpa=prior).mdpa)
    assert guidance.config.reference_schedule == "sine" and guidance.config.prior_weight == 1.0
    with pytest.raises(ValueError, match=r"`mdpa` takes .* got \['lr'\]"):
        evaluate.CompareConfig(mdpa={**evaluate.DEFAULT_MDPA.as_dict(), "lr": 0.1})
    assert evaluate.CompareConfig(mdpa=prior).mdpa == evaluate.MDPAOptions(prior_weight=1.0, reference_schedule="sine")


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
    windows = toy_windows()
    model, normalizer, classifier = tiny_compare_inputs(windows)
    config = evaluate.CompareConfig(num_clips=6, num_segments=3, num_inference_steps=2, batch_size=2,
                                    mdpa={"lam": 1.0, "energy_weighting": "ddim", "trust_region": 0.2, "init": "ramp"})
    return evaluate.compare(model, normalizer, CLASSES, windows, classifier, config)


def test_compare_end_to_end_writes_every_method(tiny_run, tmp_path):
    results = tiny_run
    assert set(results["methods"]) == {"linear", "sigmoid", "sine", "mdpa", "mdpa-adam"}
    for scores in [results["ground_truth"], *results["methods"].values()]:
        for key in ("div_k", "div_m", "accel_mean", "jerk_var"):
            assert np.isfinite(scores[key])
        # 6 clips, 66 and 32 feature dimensions: the covariances are singular, the FIDs not numbers
        assert np.isnan(scores["fid_k"]) and np.isnan(scores["fid_m"])
        assert scores["fid_problems"] == ["FID_k: FID needs more samples than its 66 feature dimensions, got 6 (a "
                                          "covariance of 6 samples is singular)",
                                          "FID_m: FID needs more samples than its 32 feature dimensions, got 6 (a "
                                          "covariance of 6 samples is singular)"]
        assert scores["num_gt"] == 6
    for scores in results["methods"].values():
        assert scores["num_generated"] == 6
        assert len(scores["energy_per_step"]) == 2 and np.asarray(scores["weights_per_step"]).shape == (2, 3)
        assert {"seam_percentile", "target_prob_end", "rise_frames", "gradual", "per_pair"} <= set(scores)
    config = results["config"]
    assert config["num_sequences"] == 2 and config["windows_per_sequence"] == 3
    assert config["pairs"] == ["everyday->dance", "everyday->jump"]
    assert config["max_batch_size"] == 128  # the CPU's default, as resolved (dpa_edge.generation.sampler)
    path = evaluate.write_json(results, tmp_path / "out.json")
    loaded = json.loads(path.read_text())
    assert set(loaded) == {"ground_truth", "methods", "config"}
    # the M-DPA knobs are written as the dict of the set ones (MDPAOptions.as_dict), as when they were a dict
    assert loaded["config"]["mdpa"] == {"lam": 1.0, "energy_weighting": "ddim", "trust_region": 0.2, "init": "ramp"}
    table = evaluate.format_table(results)
    assert "FID_k" in table and "FID_k n/a, FID_m n/a (6 clips against 6 GT clips)" in table
    assert "n/a: FID_k: FID needs more samples than its 66 feature dimensions, got 6" in table
    assert loaded["ground_truth"]["fid_k"] is None  # NaN is null in the JSON
    figures = evaluate.plot_figures(results, tmp_path / "plots")
    assert [p.name for p in figures] == ["weights.png", "energy.png", "target_probability.png"]
    assert all(p.stat().st_size > 0 for p in figures)


def test_compare_is_deterministic_and_heuristics_hold_their_weights(tiny_run):
    linear = np.asarray(tiny_run["methods"]["linear"]["weights_per_step"])
    assert np.allclose(linear, np.linspace(0, 1, 3)[None])
    mdpa = np.asarray(tiny_run["methods"]["mdpa"]["weights_per_step"])
    assert mdpa[:, 0].max() == 0.0 and mdpa[:, -1].min() == 1.0


def test_held_target_runs_every_method_over_the_first_segments():
    torch.manual_seed(0)
    model = DanceDecoder(nfeats=139, seq_len=L, latent_dim=16, ff_size=32, num_layers=1, num_heads=2,
                         cond_feature_dim=None, num_classes=len(CLASSES)).eval()
    windows = toy_windows()
    classifier = MotionClassifier(classes=CLASSES, hidden=4, window=4).eval()
    config = evaluate.CompareConfig(num_clips=8, num_segments=4, num_inference_steps=2, batch_size=2,
                                    hold_target=2, methods=("linear", "step", "mdpa"), share_matched=True)
    results = evaluate.compare(model, None, CLASSES, windows, classifier, config)
    weights = {m: np.asarray(s["weights_per_step"]) for m, s in results["methods"].items()}
    assert np.allclose(weights["linear"], [0.0, 0.5, 1.0, 1.0]) and np.allclose(weights["step"], [0, 1, 1, 1])
    assert (weights["mdpa"][:, 0] == 0).all() and (weights["mdpa"][:, 2:] == 1).all()
    assert results["config"]["hold_target"] == 2
    for scores in [results["ground_truth"], *results["methods"].values()]:  # share-matched FIDs on request
        assert np.isnan(scores["fid_k_matched"]) and np.isnan(scores["fid_m_matched"])  # too few clips for a FID
        assert sum(v["count"] for v in scores["matched_draw"].values()) == 8
    assert "FID_m sm" in evaluate.format_table(results)
    for bad, match in (({"hold_target": 3}, "1 .. K - 2 = 2"), ({"hold_target": 2, "continuation": True}, "cannot"),
                       ({"methods": ("cosine",)}, "subset"), ({"stitching": "blend"}, "`stitching` must be one of"),
                       ({"seed": -1}, "`seed` must be >= 0, got -1")):
        with pytest.raises(ValueError, match=match):
            evaluate.CompareConfig(num_segments=4, **bad)


def test_parser_builds_the_config():
    args = evaluate.build_parser().parse_args(["--num-clips", "12", "--segments", "4", "--target", "dance",
                                               "--trust-region", "0", "--methods", "sine", "mdpa"])
    config = evaluate._config_from_args(args)
    assert config.num_clips == 12 and config.num_segments == 4 and config.targets == ("dance",)
    assert config.mdpa == evaluate.MDPAOptions(trust_region=None) and config.methods == ("sine", "mdpa")
    config = evaluate._config_from_args(evaluate.build_parser().parse_args(["--hold-target", "2", "--methods", "step",
                                                                            "--stitching", "average"]))
    assert config.hold_target == 2 and config.methods == ("step",) and config.stitching == "average"
    assert evaluate.make_guidance("sine", stitching="average").config.stitching == "average"
    assert evaluate.make_guidance("mdpa-adam", stitching="average").config.stitching == "average"
    for radius in ("nan", "inf"):  # float() takes them; `> 0` would silently read NaN as "no trust region"
        with pytest.raises(ValueError, match="--trust-region must be a finite number"):
            evaluate._config_from_args(evaluate.build_parser().parse_args(["--trust-region", radius]))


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


# the optional rows (issue 9): a three-domain timeline and continuation from a real clip


@pytest.fixture(scope="module", params=[False, True], ids=["absolute-root", "root-velocity"])
def extra_run(request):
    """Linear, M-DPA and both optional rows; the root-velocity run's targets leave a timeline class uncovered."""
    torch.manual_seed(0)
    model = DanceDecoder(nfeats=139, seq_len=L, latent_dim=16, ff_size=32, num_layers=1, num_heads=2,
                         cond_feature_dim=None, num_classes=len(CLASSES)).eval()
    windows = toy_windows()
    features = motion_to_features(windows.local_rotations, windows.root_positions)
    normalizer = MinMaxNormalizer.fit(features, root_velocity=request.param)
    classifier = MotionClassifier(classes=CLASSES, hidden=4, window=4).eval()
    fine = MotionClassifier(classes=CLASSES, hidden=4, window=2).eval()
    config = evaluate.CompareConfig(num_clips=6, num_segments=3, num_inference_steps=2, batch_size=2,
                                    mdpa={"lam": 1.0, "energy_weighting": "ddim", "trust_region": 0.2, "init": "ramp"},
                                    methods=("linear", "mdpa"), targets=("dance",) if request.param else None,
                                    timeline=CLASSES, continuation=True)
    return request.param, evaluate.compare(model, normalizer, CLASSES, windows, classifier, config, fine)


def test_compare_adds_the_timeline_and_continuation_rows(extra_run, tmp_path):
    root_velocity, results = extra_run
    methods = results["methods"]
    assert list(methods) == ["linear", "mdpa", "mdpa-timeline", "mdpa-continuation"]
    for row in evaluate.EXTRA_ROWS:
        scores = methods[row]
        assert scores["num_generated"] == 6 == scores["num_gt"]
        for key in ("div_k", "div_m", "accel_mean", "jerk_var", "seam_percentile", "energy_total"):
            assert np.isfinite(scores[key]), (row, key)
        assert np.isnan(scores["fid_k"]) and scores["fid_problems"], row  # a tiny run: too few clips for a FID
        assert np.asarray(scores["weights_per_step"]).shape == (2, 3)
    timeline = methods["mdpa-timeline"]
    assert timeline["title"] == "M-DPA timeline (everyday -> dance -> jump)"
    assert [(p["class"], p["segment"]) for p in timeline["waypoints"]] == [("everyday", 0), ("dance", 1), ("jump", 2)]
    for point in timeline["waypoints"]:
        for suffix in ("", "_own"):
            assert 0.0 <= point["probability" + suffix] <= 1.0 and point["argmax_fraction" + suffix] in (0.0, 0.5, 1.0)
    assert np.allclose(np.asarray(timeline["weights_per_step"])[:, [0, 2]], [0.0, 1.0])  # waypoints pinned
    assert timeline["gt"].startswith("its own" if root_velocity else "the comparison's")
    continuation = methods["mdpa-continuation"]
    assert continuation["known_frames"] == L
    assert continuation["known_max_error"] < 1e-5 and continuation["known_max_error_features"] < 1e-6
    assert 0.0 <= continuation["boundary_seam_percentile"] <= 100.0 and np.isfinite(continuation["boundary_seam_jump"])
    assert "gradual" in continuation and "gradual" not in timeline
    config = results["config"]
    assert config["timeline_row"]["waypoints"] == "everyday:0,dance:1,jump:2" and config["timeline"] == CLASSES
    assert config["continuation_row"]["clips"] == config["num_sequences"] == 2 and config["continuation"] is True
    assert set(config["seconds"]) == set(methods)
    loaded = json.loads(evaluate.write_json(results, tmp_path / "out.json").read_text())
    assert loaded["methods"]["mdpa-timeline"]["waypoints"][1]["class"] == "dance"
    table = evaluate.format_table(results)
    assert "| M-DPA timeline (everyday -> dance -> jump) |" in table and "| M-DPA continuation |" in table
    assert "waypoint dance at segment 1" in table and "known frames vs clip" in table
    assert len(evaluate.plot_figures(results, tmp_path / "plots")) == 3


def test_the_fine_instrument_scores_every_row_with_its_own_window(extra_run):
    _, results = extra_run
    methods = results["methods"]
    assert results["config"]["fine_instrument_frames"] == 2
    for name, scores in methods.items():
        fine = scores["fine"]
        assert fine["frames"] == 2 and len(fine["curve"]) == len(fine["curve_centres"])
        assert len(fine["curve"]) == len(scores["curve"]) + 2  # a window 2 frames shorter slides 2 more times
        assert 0.0 <= fine["target_prob_end"] <= 1.0
        assert ("gradual" in fine) == (name != "mdpa-timeline")  # gradualness needs the linear row of the pair
    ratio = methods["linear"]["fine"]["rise_ratio"]
    assert ratio == 1.0 or math.isnan(ratio)  # linear against itself (NaN where no pair rises)
    assert "gradual fine" in evaluate.format_table(results)


def test_fine_classifiers_train_on_cut_windows_and_loading_checks_their_length(tmp_path):
    windows = toy_windows()
    fine = evaluate.load_classifier(tmp_path / "fine", windows, frames=4)
    assert fine.config.window == 4 and (tmp_path / "fine" / "config.json").is_file()
    assert evaluate.load_classifier(tmp_path / "fine", frames=4).config.window == 4
    with pytest.raises(ValueError, match="trained on 4-frame windows, not 2"):
        evaluate.load_classifier(tmp_path / "fine", frames=2)
    assert "gradual fine" not in evaluate.format_table(
        {"ground_truth": {"fid_k": 1.0, "fid_m": 1.0, "num_generated": 1, "num_gt": 1}, "methods": {}})


def test_optional_rows_leave_the_other_rows_as_they_were(extra_run, tiny_run):
    root_velocity, results = extra_run
    if root_velocity:
        pytest.skip("tiny_run uses the absolute-root normaliser and every target")
    for method in ("linear", "mdpa"):
        before, after = tiny_run["methods"][method], results["methods"][method]
        for key in ("fid_k", "fid_m", "seam_percentile", "target_prob_end", "energy_per_step", "weights_per_step"):
            np.testing.assert_equal(after[key], before[key], err_msg=f"{method} {key}")  # NaN FIDs alike
    np.testing.assert_equal(results["ground_truth"], tiny_run["ground_truth"])  # NaN FIDs alike


def test_timeline_waypoints_spacing_and_errors():
    assert evaluate.timeline_waypoints(("a", "b", "c"), 7) == [("a", 0), ("b", 3), ("c", 6)]
    assert [s for _, s in evaluate.timeline_waypoints(tuple("abc"), 4)] == [0, 2, 3]  # 0, K//2, K-1
    assert [s for _, s in evaluate.timeline_waypoints(tuple("abcd"), 7)] == [0, 2, 4, 6]
    assert evaluate.timeline_waypoints(tuple("abc"), 5, (0, 1, 4)) == [("a", 0), ("b", 1), ("c", 4)]
    with pytest.raises(ValueError, match="needs 3 to K = 5 class names"):
        evaluate.timeline_waypoints(tuple("ab"), 5)
    with pytest.raises(ValueError, match="needs 3 to K = 3 class names"):
        evaluate.timeline_waypoints(tuple("abcd"), 3)
    with pytest.raises(ValueError, match=r"unknown timeline class\(es\) \['walk'\]; the model's classes are: everyday"):
        evaluate.timeline_waypoints(("everyday", "walk", "jump"), 3, classes=CLASSES)
    with pytest.raises(ValueError, match="strictly increasing"):
        evaluate.timeline_waypoints(tuple("abc"), 5, (0, 3, 3))
    with pytest.raises(ValueError, match="sequence of class names, got the string"):
        evaluate.timeline_waypoints("everyday,dance,jump", 5)
    with pytest.raises(ValueError, match="one segment per class"):
        evaluate.timeline_waypoints(tuple("abc"), 5, (0, 4))
    with pytest.raises(ValueError, match="needs 3 to"):
        evaluate.CompareConfig(timeline=("everyday", "dance"))
    with pytest.raises(ValueError, match="`timeline_segments` needs `timeline`"):
        evaluate.CompareConfig(timeline_segments=(0, 2, 4))


def test_parser_takes_timeline_and_continuation(capsys):
    parse = evaluate.build_parser().parse_args
    default = evaluate._config_from_args(parse([]))
    assert default.timeline is None and default.timeline_segments is None and default.continuation is False
    config = evaluate._config_from_args(parse(["--timeline", "everyday, martial,climb", "--continuation"]))
    assert config.timeline == ("everyday", "martial", "climb") and config.timeline_segments is None
    assert config.continuation is True
    config = evaluate._config_from_args(parse(["--timeline", "everyday:0,martial:1,climb:4"]))
    assert config.timeline_segments == (0, 1, 4)
    for bad in ("everyday:0,martial,climb:4", "everyday,,climb", "everyday:x,martial:1,climb:4"):
        with pytest.raises(SystemExit) as exit_:
            parse(["--timeline", bad])
        assert exit_.value.code == 2
    with pytest.raises(SystemExit) as exit_:  # refused before any model is loaded
        evaluate.main(["--timeline", "everyday,dance", "--segments", "5"])
    assert exit_.value.code == 2 and "needs 3 to K = 5 class names" in capsys.readouterr().err
    parser = evaluate.build_parser()
    with pytest.raises(SystemExit) as exit_:
        evaluate._check_timeline_arg(parser, parser.parse_args(["--timeline", "everyday,walk,jump"]), CLASSES)
    assert exit_.value.code == 2 and "the model's classes are: everyday, dance, jump" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:  # a config the protocol refuses: a usage error, not a traceback
        evaluate.main(["--hold-target", "4", "--segments", "5"])
    assert exit_.value.code == 2 and "`hold_target` must be 1 .. K - 2 = 3" in capsys.readouterr().err


def test_continuation_clips_come_from_the_gt_rows_half():
    windows = toy_windows(per_class=24)
    labels = windows.labels.numpy()
    reference, second, _ = evaluate.ground_truth_draws(labels, CLASSES, CLASSES, 12, block=6)
    clips = evaluate.continuation_clips(windows, "everyday", 10, block=6)
    assert len(set(clips.tolist())) == 10 and set(labels[clips].tolist()) == {0}
    assert not set(clips.tolist()) & set(reference.tolist())  # never a reference window
    cycled = evaluate.continuation_clips(windows, "everyday", 30, block=6)
    assert len(set(cycled.tolist())) == 12 and np.array_equal(cycled[:12], cycled[12:24])
    assert np.array_equal(evaluate.continuation_clips(windows, "everyday", 10, block=6), clips)
    with pytest.raises(ValueError, match="no held-out windows of the source class 'walk'"):
        evaluate.continuation_clips(windows, "walk", 2)


class _LengthClassifier:
    """A stand-in classifier: class 0 for windows of L frames, class 1 for shorter ones."""

    classes = ("long", "short")

    def class_index(self, name):
        return self.classes.index(name)

    def predict_proba(self, positions):
        short = float(positions.shape[1] < L)
        return torch.tensor([[1.0 - short, short]]).expand(positions.shape[0], 2)


def test_waypoint_recognition_reads_the_segment_and_its_own_frames():
    positions = torch.zeros(2, L + 2 * (L // 2), 22, 3)  # K = 3 segments
    points = evaluate.waypoint_recognition(_LengthClassifier(), positions, [("long", 0), ("short", 2)], L, L // 2)
    assert points[0] == {"class": "long", "segment": 0, "probability": 1.0, "argmax_fraction": 1.0,
                         "probability_own": 0.0, "argmax_fraction_own": 0.0}
    assert points[1]["probability"] == 0.0 and points[1]["argmax_fraction_own"] == 1.0


def test_the_command_line_defaults_to_the_shipped_classifiers():
    parser = evaluate.build_parser()
    classes = ("everyday", "dance")
    def folders(argv, window):
        args = parser.parse_args(argv)
        return evaluate.classifier_folders(args.classifier, args.fine_classifier, args.fine_frames, window, classes)

    folder, fine, use_fine = folders([], 30)
    assert (folder, fine, use_fine) == (evaluate.DEFAULT_CLASSIFIER_DIR, evaluate.DEFAULT_FINE_CLASSIFIER_DIR, True)
    for directory, window in ((folder, 30), (fine, 10)):
        loaded = evaluate.load_classifier(directory, frames=window)
        assert loaded.config.window == window and set(classes) <= set(loaded.classes)
    assert folders(["--fine-classifier", "none"], 30)[1:] == (None, False)
    # a model or window the shipped ones do not fit trains its own (None), as without them
    assert folders(["--fine-frames", "5"], 20)[:2] == (None, None)


def test_a_models_own_classifier_is_cached_with_its_accuracy_and_reused_for_the_same_data(tmp_path):
    from dpa_edge.evaluation.instruments import CLASSIFIER_RECORD, cache_folders, cached_classifier

    train, test = toy_windows(), toy_windows(per_class=4)
    folder, fine_folder = cache_folders(tmp_path / "model", 4)
    assert (folder.name, fine_folder.name) == ("classifier", "classifier_4f")
    lines = []
    data = {"dataset": "aist_amass", "aist_dir": "/data/aist"}
    trained, record = cached_classifier(folder, train, test, data=data, report=lines.append)
    assert not record["reused"] and "trained on 24 training windows" in lines[0] and f"saved in {folder}" in lines[0]
    saved = json.loads((folder / CLASSIFIER_RECORD).read_text())
    assert saved["data"] == data and saved["classes"] == list(CLASSES) and saved["window"] == L
    assert saved["held_out"] == held_out_accuracy(trained, test) == record["held_out"]
    assert sum(saved["held_out"]["count"].values()) == 12 and "on 12 windows" in lines[0]
    assert not [p for p in folder.parent.iterdir() if p.name.startswith(".")]  # the staging folder is gone
    again, record = cached_classifier(folder, train, test, data=data, report=lines.append)
    assert record["reused"] and "reusing" in lines[1]
    assert all(torch.equal(a, b) for a, b in zip(trained.state_dict().values(), again.state_dict().values()))
    # other data (or another window) trains a new one over the cached one
    _, record = cached_classifier(folder, train, test, data={**data, "aist_dir": "/other"}, report=lines.append)
    assert not record["reused"] and "trained with another data" in lines[2]
    assert json.loads((folder / CLASSIFIER_RECORD).read_text())["data"]["aist_dir"] == "/other"
    fine, record = cached_classifier(fine_folder, train, test, data=data, frames=4, report=lines.append)
    assert fine.config.window == 4 and sum(record["held_out"]["count"].values()) == 12 * (L // 4)
    # without a folder, or on a process that must not write, nothing is saved
    _, record = cached_classifier(tmp_path / "elsewhere", train, test, data=data, save=False)
    assert not (tmp_path / "elsewhere").exists() and not record["reused"]


def test_held_out_accuracy_reads_windows_of_a_subset_of_the_classifiers_classes():
    windows = toy_windows(per_class=2)
    classifier = MotionClassifier(classes=("jump", "other", *CLASSES[:2]), hidden=4, window=4).eval()
    subset = WindowSet(windows.local_rotations, windows.root_positions, windows.labels, CLASSES, windows.clip_names)
    scores = held_out_accuracy(classifier, subset)
    assert scores["count"] == {"jump": 2, "other": 0, "everyday": 2, "dance": 2}
    with pytest.raises(ValueError, match=r"not the windows' classes \['floor'\]"):
        held_out_accuracy(classifier, WindowSet(windows.local_rotations, windows.root_positions,
                                                         windows.labels, ("everyday", "dance", "floor"),
                                                         windows.clip_names))


def test_the_class_checks_name_the_class_its_counts_and_what_to_do():
    from dpa_edge.data.sources import SplitWindows, summarize_windows

    train, test = toy_windows(), toy_windows(per_class=2)
    keep = test.labels != 2
    keep[torch.nonzero(test.labels == 2)[0]] = True  # one held-out window of jump
    test = WindowSet(test.local_rotations[keep], test.root_positions[keep], test.labels[keep], CLASSES,
                     tuple(n for n, k in zip(test.clip_names, keep.tolist()) if k))
    split = SplitWindows(train, test, summarize_windows(train, test))
    evaluate.check_compare_classes(split, ["everyday", "dance"], "model")
    with pytest.raises(ValueError, match=r"class 'jump' has 1 held-out window \(from 1 held-out sequence; training "
                                         r"has 1 sequence, 8 windows\) and needs at least 2 .* Leave such a class out "
                                         r"\(--source, --target\)"):
        evaluate.check_compare_classes(split, ["everyday", "jump"], "model")
    evaluate.check_compare_classes(split, ["everyday", "dance"], "model", share_matched=True)  # 1 is enough there


def test_classifier_folders_fall_back_to_the_models_cache():
    classes = ("break", "everyday")  # not the shipped classifiers' classes
    assert evaluate.classifier_folders(None, None, 10, 150, classes, "m") == (
        Path("m") / "classifier", Path("m") / "classifier_10f", True)
    assert evaluate.classifier_folders(None, "none", 10, 150, classes, "m")[1:] == (None, False)
    shipped = evaluate.classifier_folders(None, None, 10, 30, ("everyday", "dance"), "m")
    assert shipped[:2] == (evaluate.DEFAULT_CLASSIFIER_DIR, evaluate.DEFAULT_FINE_CLASSIFIER_DIR)


def test_tasks_in_turns_run_once_each_and_every_result_comes_back_in_order():
    from dpa_edge.evaluation.generate import in_turns

    calls = []
    done = in_turns({name: (lambda name=name: calls.append(name) or name.upper()) for name in ("b", "a", "c")})
    assert calls == ["b", "a", "c"] and list(done) == ["b", "a", "c"]
    assert [result for result, _ in done.values()] == ["B", "A", "C"] and all(s >= 0 for _, s in done.values())


@pytest.mark.slow
def test_two_processes_share_the_tasks_in_turns(tmp_path):
    import os
    import subprocess
    import sys

    script = tmp_path / "turns.py"
    script.write_text(
        "import json, sys\n"
        "from dpa_edge.evaluation.generate import in_turns, process_state\n"
        "rank = process_state().process_index\n"
        "done = in_turns({name: (lambda: rank) for name in 'abc'})\n"
        "out = {'rank': rank, 'done': {k: v[0] for k, v in done.items()}}\n"
        "open(sys.argv[1] + f'/rank{rank}.json', 'w').write(json.dumps(out))\n")
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", str(script), str(tmp_path)]
    ran = subprocess.run(command, capture_output=True, text=True, timeout=300,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert ran.returncode == 0, ran.stderr[-3000:]
    lines = [json.loads((tmp_path / f"rank{rank}.json").read_text()) for rank in (0, 1)]
    assert sorted(line["rank"] for line in lines) == [0, 1]
    for line in lines:  # task i ran on process i mod 2, and every process has every result
        assert line["done"] == {"a": 0, "b": 1, "c": 0}


def test_the_samplers_model_call_size_is_the_devices_default_only_when_unset():
    model = DanceDecoder(nfeats=139, seq_len=20, latent_dim=16, ff_size=32, num_layers=1, num_heads=2).eval()
    assert make_sampler(model, None, evaluate.CompareConfig()).max_batch_size == 128
    assert make_sampler(model, None, evaluate.CompareConfig(max_batch_size=40)).max_batch_size == 40
    with pytest.raises(ValueError, match="max_batch_size"):
        make_sampler(model, None, evaluate.CompareConfig(max_batch_size=0))
