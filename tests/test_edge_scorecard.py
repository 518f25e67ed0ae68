"""The scorecard at a chosen pace (`dpa_edge.evaluation.scorecard`, ``dpa-motion compare --paced``) and its pieces.

The tiny run: the tiny DanceDecoder of `test_edge_evaluate`, and a fine instrument trained on that model's own
single-class sequences (sampled as the comparison samples), so that it reads the transition the mixing makes; the
calibration is a given response for both pairs (read as the source up to w = 1/2, as the shipped model's).
"""

import json
import math

import numpy as np
import pytest
import torch
from diffusers import DDIMScheduler
from edge_helpers import tiny_compare_inputs
from test_edge_evaluate import CLASSES, toy_windows
from test_edge_export import make_tiny_model_dir

from dpa_edge.data.windows import WindowSet, cut_windows
from dpa_edge.evaluation import compare as evaluate
from dpa_edge.evaluation import metrics
from dpa_edge.evaluation.calibration import CALIBRATION_FILE
from dpa_edge.evaluation.classifier import MotionClassifier, train_classifier
from dpa_edge.evaluation.generate import make_sampler
from dpa_edge.evaluation.protocol import share_matched_draw
from dpa_edge.evaluation.report import format_paced_table, plot_pace_frontier, write_json
from dpa_edge.evaluation.scorecard import (
    CONTRACT_KEYS,
    DEFAULT_CENTRES,
    PACED_METHODS,
    PACES,
    REFINEMENTS,
    TUNING_SEED_OFFSET,
    WarpedSchedule,
    choose_knob,
    knob_name,
    pace_axis,
    pace_estimate,
    step_weights,
)
from dpa_edge.generation.methods import make_guidance
from dpa_edge.generation.sampler import null_condition
from dpa_edge.model.representation import features_to_motion
from dpa_guidance import Calibration, LongRangeSampler, ScheduleGuidance
from dpa_guidance.pace import DEFAULT_PACE_PRIOR_WEIGHT, CalibratedControlEnergyGuidance
from dpa_guidance.schedules import knot_schedule
from dpa_guidance.testing import NULL_CLASS, GaussianClassModel

pytestmark = pytest.mark.usefixtures("one_thread")

K = 4
RESPONSE = (0.01, 0.02, 0.05, 0.6, 0.9)
GRID = (0.0, 0.25, 0.5, 0.75, 1.0)


def tiny_calibration(pairs=(("everyday", "dance"), ("everyday", "jump"))) -> Calibration:
    return Calibration(GRID, {pair: RESPONSE for pair in pairs}, metadata={"instrument": {"window_frames": 4}})


def own_instrument(model, normalizer, config) -> MotionClassifier:
    """A 2-frame classifier of the tiny model's own single-class sequences (every segment the same class)."""
    sampler = make_sampler(model, normalizer, config)
    rotations, roots, labels = [], [], []
    for c in range(len(CLASSES)):
        with torch.no_grad():
            out = sampler.sample(torch.tensor(c), torch.tensor(c), null_condition(model), num_segments=K, batch_size=6,
                                 feature_dim=model.config.nfeats, guidance=ScheduleGuidance("linear"),
                                 num_inference_steps=config.num_inference_steps, eta=1.0,
                                 generator=torch.Generator().manual_seed(c), progress=False)  # fmt: skip
        r, p = features_to_motion(normalizer.unnormalize(out.sequence))
        rotations.append(r)
        roots.append(p)
        labels += [c] * len(r)
    windows = WindowSet(torch.cat(rotations), torch.cat(roots), torch.tensor(labels), CLASSES,
                        tuple(f"generated{i}" for i in range(len(labels))))  # fmt: skip
    return train_classifier(cut_windows(windows, 2), hidden=16, epochs=80, seed=0)


@pytest.fixture(scope="module")
def scorecard():
    windows = toy_windows()
    model, normalizer, classifier = tiny_compare_inputs(windows)
    plain = evaluate.CompareConfig(num_clips=8, num_segments=K, num_inference_steps=2, batch_size=4)
    fine = own_instrument(model, normalizer, plain)
    paced = evaluate.CompareConfig(num_clips=8, num_segments=K, num_inference_steps=2, batch_size=4,
                                   paces=tuple(PACES), pace_grid=(0.5, 1.0, 2.0), pace_tuning_sequences=4)
    results = evaluate.compare(model, normalizer, CLASSES, windows, classifier, paced, fine, tiny_calibration())
    without = evaluate.compare(model, normalizer, CLASSES, windows, classifier, plain, fine)
    return results, without, (model, normalizer, windows, classifier, fine)


# ------------------------------------------------------------------------------------ the JSON contract


def test_the_paced_section_has_every_pace_method_and_contract_key(scorecard, tmp_path):
    results, _, _ = scorecard
    loaded = json.loads(write_json(results, tmp_path / "out.json").read_text())
    assert set(loaded["paced"]) == {"fast", "medium", "slow"}
    for pace, rows in loaded["paced"].items():
        assert list(rows) == list(PACED_METHODS)
        for method, entry in rows.items():
            for key in CONTRACT_KEYS:  # a tiny run's FIDs are not defined (too few clips): null in the JSON
                expected = type(None) if key.startswith("fid") else float
                assert isinstance(entry[key], expected), (pace, method, key, entry[key])
            assert 0.0 <= entry["crossing"] <= 1.0 and entry["rise"] > 0 and entry["foot_sliding"] >= 0
            assert entry["target_crossing"] == pytest.approx(PACES[pace])
            assert entry["knob"]["name"] == knob_name(method)
            # the contract's FIDs are the share-matched ones; the class-balanced ones are kept beside them (a tiny
            # run has too few clips for either to be defined: both null)
            assert "fid_k_balanced" in entry and entry["fid_k_balanced"] is None and entry["fid_m_balanced"] is None
    config = loaded["paced_config"]
    assert config["chosen"]["medium"]["step"] in range(1, K)
    assert config["tuning_sequence_ids"] == [TUNING_SEED_OFFSET, TUNING_SEED_OFFSET + 3]
    assert config["scoring_sequence_ids"][1] < TUNING_SEED_OFFSET  # tuning seeds are disjoint from the scored ones
    assert config["prior_weight"] == DEFAULT_PACE_PRIOR_WEIGHT
    assert len(config["tuning"]["linear"]["crossings"]) == 3 and len(config["tuning"]["step"]["knobs"]) == K - 1
    assert len(config["tuning"]["calibrated"]["knobs"]) == len(DEFAULT_CENTRES)
    for pace, rows in config["refined"].items():  # a secant step adds the chosen knob unless at the grid's edge
        for method, measured in rows.items():
            grid = len(config["tuning"][method]["knobs"])
            edge = loaded["paced"][pace][method]["knob"]["at_grid_edge"]
            assert len(measured["knobs"]) == grid + (0 if method == "step" or edge else REFINEMENTS), (pace, method)
    assert {"foot_sliding", "fid_k", "accel_mean"} <= set(config["ground_truth"])


def test_the_knob_chosen_on_tuning_seeds_moves_the_pace_in_order(scorecard):
    results, _, _ = scorecard
    for method in PACED_METHODS:
        tuned = results["paced_config"]["tuning"][method]
        chosen = [results["paced_config"]["chosen"][p][method] for p in ("fast", "medium", "slow")]
        assert chosen == sorted(chosen), (method, chosen, tuned)  # a later pace never asks for an earlier knob
        entry = results["paced"]["medium"][method]
        knob = entry["knob"]
        if not knob["at_grid_edge"] and method != "step":
            assert knob["expected_crossing"] == pytest.approx(PACES["medium"])


def test_the_table_one_rows_are_left_as_they_were(scorecard):
    results, without, _ = scorecard
    assert results["methods"].keys() == without["methods"].keys()
    for method, scores in without["methods"].items():
        for key in ("fid_k", "fid_m", "pj", "seam_percentile", "weights_per_step", "curve"):
            np.testing.assert_equal(results["methods"][method][key], scores[key], err_msg=f"{method} {key}")
    np.testing.assert_equal(results["ground_truth"], without["ground_truth"])  # NaN FIDs alike
    assert "paced" not in without and "fid_k_matched" not in without["methods"]["linear"]
    assert "paces" not in without["config"] and results["config"]["paces"] == ("fast", "medium", "slow")


def test_share_matched_draws_have_each_rows_class_mix(scorecard):
    results, _, _ = scorecard
    for rows in results["paced"].values():
        for entry in rows.values():
            shares, drawn = entry["clip_classes"], entry["matched_draw"]
            assert sum(v["count"] for v in drawn.values()) == entry["num_generated"] == 8
            for name, share in shares.items():  # the draw's count of each class: its share of the clips, rounded
                assert abs(drawn.get(name, {"count": 0})["count"] - share * 8) < 1.0, (name, shares, drawn)
    labels = np.repeat([0, 1, 2], [30, 30, 30])
    indices, _ = share_matched_draw(labels, CLASSES, {"everyday": 0.5, "dance": 0.25, "jump": 0.25}, 40)
    assert np.bincount(labels[indices], minlength=3).tolist() == [20, 10, 10]


def test_the_table_and_the_frontier_figure(scorecard, tmp_path):
    results, _, _ = scorecard
    table = format_paced_table(results)
    assert "### fast (crossing at 0.333)" in table and "| M-DPA (exact) |" in table and "foot slide" in table
    assert "knob of Step (hard switch): switching segment j" in table
    path = plot_pace_frontier(results, tmp_path / "plots")
    assert path.name == "pace_frontier.png" and path.stat().st_size > 0


# ------------------------------------------------------------------------------------ the pace measure


@pytest.mark.parametrize("stitching, offset", [("copy", 0.0), ("crossfade", 0.5)])
def test_the_pace_of_a_hard_switch_at_segment_j_is_js_position(stitching, offset):
    """Two point-mass classes (an analytic model, variance ~0): a hard switch makes source frames, then target ones.

    The instrument reads a window's share of target frames (the projection on mu_t - mu_s), so the mean curve is
    1/2 exactly where a window straddles the switch evenly. Under copy stitching segment j's head is segment j-1's
    tail and the target starts at j's own frames: the crossing is j / (K - 1), j's position. Under crossfade the
    two blend symmetrically across their overlap: (j - 1/2) / (K - 1).
    """
    length, overlap, segments = 8, 4, 5
    scheduler = DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="sample", clip_sample=False)
    means = torch.tensor([[0.0, 0.0], [1.0, -1.0]], dtype=torch.float64)
    model = GaussianClassModel(means, length, variance=1e-8, alphas_cumprod=scheduler.alphas_cumprod)
    sampler = LongRangeSampler(model, scheduler, segment_length=length, overlap=overlap)
    delta = means[1] - means[0]
    for j in range(1, segments):
        guidance = ScheduleGuidance(knot_schedule(step_weights(j, segments)), guidance_scale=1.0, stitching=stitching)
        sequence = sampler.sample(torch.tensor(0), torch.tensor(1), torch.tensor(NULL_CLASS), num_segments=segments,
                                  batch_size=2, feature_dim=2, guidance=guidance, num_inference_steps=10,
                                  generator=torch.Generator().manual_seed(j), progress=False).sequence.double()
        share = (sequence - means[0]) @ delta / float(delta @ delta)  # (B, T): 0 source frame, 1 target frame
        curve = share.unfold(1, 4, 1).mean(-1).mean(0)  # 4-frame windows
        centres = np.arange(len(curve)) + 1.5
        pace = pace_estimate(curve.numpy(), centres, segments, length, overlap)
        assert pace["crossing"] == pytest.approx((j - offset) / (segments - 1), abs=2e-3), (stitching, j)


def test_pace_estimate_of_a_ramp_and_of_a_curve_that_never_crosses():
    first, span = pace_axis(5, 30, 15)
    assert (first, span) == (14.5, 60.0)
    centres = np.arange(4.5, 86.0)  # 10-frame windows along 90 frames
    ramp = np.clip((centres - 24.5) / 40.0, 0.0, 1.0)  # 0 until frame 24.5, 1 from frame 64.5
    pace = pace_estimate(ramp, centres, 5, 30, 15)
    assert pace["crossing_frame"] == pytest.approx(44.5) and pace["crossing"] == pytest.approx(0.5)
    assert pace["rise_frames"] == pytest.approx(32.0) and pace["rise"] == pytest.approx(32.0 / 60.0)
    never = pace_estimate(0.4 * ramp, centres, 5, 30, 15)
    assert math.isnan(never["crossing"]) and math.isnan(never["rise"])  # rises by 0.4 < MIN_RISE
    early = pace_estimate(np.ones_like(centres), centres, 5, 30, 15)
    assert early["crossing"] == 0.0 and early["crossing_frame"] == 4.5  # before the source's centre: clipped


def test_choose_knob_inverts_the_measured_crossings():
    knobs = [0.5, 1.0, 2.0]
    chosen = choose_knob("linear", knobs, [0.3, 0.45, 0.7], 0.5)
    assert chosen["value"] == pytest.approx(2 ** 0.2) and not chosen["at_grid_edge"]  # a fifth of log 1 .. log 2
    noisy = choose_knob("linear", knobs, [0.4, 0.35, 0.7], 0.5)  # made monotone: 0.375, 0.375, 0.7
    assert 1.0 < noisy["value"] < 2.0 and noisy["expected_crossing"] == pytest.approx(0.5)
    beyond = choose_knob("sine", knobs, [0.3, 0.45, math.nan], 0.9)  # NaN: never crossed, read as 1
    assert beyond["value"] == pytest.approx(2 ** (0.45 / 0.55)) and not beyond["at_grid_edge"]
    edge = choose_knob("linear", knobs, [0.4, 0.5, 0.6], 0.2)
    assert edge == {"value": 0.5, "expected_crossing": 0.4, "at_grid_edge": True}
    assert choose_knob("step", [1, 2, 3], [0.2, 0.45, 0.8], 0.6)["value"] == 2
    assert choose_knob("step", [1, 2, 3], [0.2, 0.45, 0.8], 0.9)["at_grid_edge"]
    centred = choose_knob("mdpa", [0.3, 0.5, 0.7], [0.3, 0.45, 0.7], 0.5)  # a centre: linear in c
    assert centred["value"] == pytest.approx(0.5 + 0.2 * 0.05 / 0.25)


def test_the_knobs_warp_the_schedules_and_switch_the_step():
    u = torch.linspace(0, 1, 5, dtype=torch.float64)
    torch.testing.assert_close(WarpedSchedule("linear", 2.0)(u), u**2)
    warped = WarpedSchedule("sine", 0.5)(u)
    assert warped[0] == 0 and warped[-1] == 1 and (warped[1:-1] > torch.sin(0.5 * math.pi * u)[1:-1]).all()
    assert step_weights(2, 5) == (0, 0, 1, 1, 1)
    with pytest.raises(ValueError, match=r"segment 1 \.\. K - 1 = 4, got 5"):
        step_weights(5, 5)


def test_mdpa_at_a_pace_is_made_by_make_guidance_and_the_paper_objective_stays_without():
    pace = tiny_calibration().schedule("everyday", "dance", (0.0, 0.2, 1.0))
    exact, adam = make_guidance("mdpa", pace=pace), make_guidance("mdpa-adam", pace=pace)
    assert isinstance(exact, CalibratedControlEnergyGuidance) and exact.config.solver == "exact"
    assert adam.config.solver == "adam" and isinstance(adam, CalibratedControlEnergyGuidance)
    assert exact.config.prior_weight == DEFAULT_PACE_PRIOR_WEIGHT and exact.config.lam == 10.0
    assert exact.config.init == "reference" and exact.config.stitching == "crossfade"
    assert make_guidance("mdpa", mdpa={"prior_weight": 7.0}, pace=pace).config.prior_weight == 7.0
    assert type(make_guidance("mdpa")).__name__ == "ControlEnergyGuidance"  # the paper's objective, as it was
    with pytest.raises(ValueError, match="method 'sine' takes no `pace`"):
        make_guidance("sine", pace=pace)
    with pytest.raises(ValueError, match="reference_schedule 'sine' would replace them"):
        make_guidance("mdpa", mdpa={"reference_schedule": "sine", "prior_weight": 1.0}, pace=pace)


def test_foot_sliding_is_the_contact_speed_of_the_feet():
    frames, joints = 10, 22
    clips = np.zeros((1, frames, joints, 3))
    clips[..., 2] = 0.9  # every joint high, the feet set below
    feet = [metrics.SMPL_JOINT_NAMES.index(n) for n in ("lankle", "rankle", "ltoes", "rtoes")]
    clips[:, :, feet, 2] = 0.0  # planted
    assert metrics.foot_sliding(clips, 30.0)["foot_sliding"] == 0.0
    clips[:, :, feet, 0] = 0.01 * np.arange(frames)[:, None]  # skating at 0.01 m per frame = 0.3 m/s
    scores = metrics.foot_sliding(clips, 30.0)
    assert scores["foot_sliding"] == pytest.approx(0.3) and scores["foot_contact_fraction"] == 1.0
    lifted = clips.copy()
    lifted[:, :, feet[1], 2] = lifted[:, :, feet[3], 2] = 0.3  # the right foot in the air: not in contact
    scores = metrics.foot_sliding(lifted, 30.0)
    assert scores["foot_sliding"] == pytest.approx(0.3) and scores["foot_contact_fraction"] == 0.5
    with pytest.raises(ValueError, match=r"\(N, T, J, 3\) joint positions"):
        metrics.foot_sliding(clips[0], 30.0)


# ------------------------------------------------------------------------------------ bad input


def test_an_unknown_pace_is_refused_naming_the_paces(capsys):
    with pytest.raises(ValueError, match=r"unknown or repeated pace\(s\) \['quick'\]; choose from: fast, medium, slow"):
        evaluate.CompareConfig(paces=("quick",))
    with pytest.raises(SystemExit) as exit_info:
        evaluate.build_parser().parse_args(["--paced", "fast,quick"])
    assert exit_info.value.code == 2 and "choose from: fast, medium, slow" in capsys.readouterr().err
    args = evaluate.build_parser().parse_args(["--paced"])
    assert evaluate._config_from_args(args).paces == ("fast", "medium", "slow")
    assert evaluate._config_from_args(evaluate.build_parser().parse_args([])).paces is None  # off by default
    with pytest.raises(ValueError, match="cannot be combined with `hold_target`"):
        evaluate.CompareConfig(paces=("fast",), hold_target=2)
    with pytest.raises(ValueError, match=r"`paced_methods` must be a non-empty subset of \['linear'.*got \['cfg'\]"):
        evaluate.CompareConfig(paces=("fast",), paced_methods=("cfg",))


def test_a_model_without_calibration_is_refused_saying_how_to_make_one(capsys, tmp_path):
    directory = make_tiny_model_dir(tmp_path / "model")
    assert evaluate.main(["--model", str(directory), "--paced", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"has no calibration ({directory / CALIBRATION_FILE} is missing)" in err
    assert f"make one with `dpa-motion calibrate --model {directory}`" in err
    assert evaluate.main(["--model", str(directory), "--paced", "--fine-classifier", "none"]) == 2
    assert "--paced reads the pace with the fine instrument" in capsys.readouterr().err


def test_compare_refuses_a_scorecard_it_cannot_pace_before_generating(scorecard):
    _, _, (model, normalizer, windows, classifier, fine) = scorecard
    config = evaluate.CompareConfig(num_clips=4, num_segments=K, num_inference_steps=1, paces=("fast",))
    with pytest.raises(ValueError, match="needs the model's calibration"):
        evaluate.compare(model, normalizer, CLASSES, windows, classifier, config, fine)
    with pytest.raises(ValueError, match="reads the pace with the fine instrument"):
        evaluate.compare(model, normalizer, CLASSES, windows, classifier, config, None, tiny_calibration())
    with pytest.raises(ValueError, match="cannot pace the compared pairs: the calibration has no response for "
                                         "everyday -> jump"):
        evaluate.compare(model, normalizer, CLASSES, windows, classifier, config, fine,
                         tiny_calibration([("everyday", "dance")]))


def test_compare_help_puts_the_diagnostic_options_in_their_own_group():
    parser = evaluate.build_parser()
    groups = {group.title: {a.dest for a in group._group_actions} for group in parser._action_groups}
    assert groups["diagnostics"] == {"hold_target", "share_matched", "frame_time", "feature_set"}
    assert {"paced", "pace_grid", "pace_tuning_sequences"} == groups["the scorecard at a chosen pace"]
    help_text = parser.format_help()
    section = help_text.split("\ndiagnostics:\n")[1]  # the group is the last one shown
    assert all(f"--{name}" in section for name in ("hold-target", "share-matched", "frame-time", "feature-set"))
    assert "--num-clips" not in section and "step, the hard switch" in help_text
