"""`dpa-motion calibrate` and the calibrated schedule of ``dpa-motion transition`` (`evaluation.calibration`)."""

import hashlib
import json
import shutil

import numpy as np
import pytest
import torch
from edge_helpers import run

from dpa_edge.evaluation.calibration import CALIBRATION_FILE, DEFAULT_GRID, DEFAULT_SAMPLES, load_calibration, pair_seed
from dpa_edge.generation import methods
from dpa_edge.model.pretrained import DEFAULT_MODEL_DIR, load_pretrained
from dpa_guidance import Calibration
from dpa_guidance.pace import MIN_RESPONSE_SPAN, inverse_response, progress_profile

GRID = (0.0, 0.25, 0.5, 0.75, 1.0)
RESPONSE = (0.01, 0.02, 0.05, 0.6, 0.9)  # read as the source up to w = 1/2, as the shipped model does


def weights_sha256(directory):
    return hashlib.sha256((directory / "diffusion_pytorch_model.safetensors").read_bytes()).hexdigest()


@pytest.fixture
def calibrated_dir(model_dir, tmp_path):
    """A copy of the tiny model with a calibration of known response for everyday -> dance."""
    directory = shutil.copytree(model_dir, tmp_path / "calibrated")
    Calibration(GRID, {("everyday", "dance"): RESPONSE},
                metadata={"model": {"weights_sha256": weights_sha256(directory)},
                          "sampler": {"guidance_scale": 2.0}}).save(directory / CALIBRATION_FILE)  # fmt: skip
    return directory


def transition(directory, out, *extra):
    return ["transition", "--quiet", "--model", directory, "--source", "everyday", "--target", "dance",
            "--segments", 5, "--steps", 2, "--out", out, "--method", "calibrated", *extra]  # fmt: skip


def test_calibrate_writes_the_response_and_what_it_was_measured_with(capsys, model_dir, tmp_path):
    directory = shutil.copytree(model_dir, tmp_path / "model")
    code, out, err = run(capsys, "calibrate", "--model", directory, "--grid", "0,0.5,1", "--samples", 2, "--steps", 2,
                         "--classes", "everyday,dance", "--seed", 5)  # fmt: skip
    assert code == 0, err
    assert f"wrote {directory / CALIBRATION_FILE} (2 pairs x 3 weights x 2 samples" in out
    calibration = Calibration.load(directory / CALIBRATION_FILE)
    assert calibration.pairs == (("everyday", "dance"), ("dance", "everyday"))
    assert calibration.weights == (0.0, 0.5, 1.0)
    for pair in calibration.pairs:
        assert all(0 <= p <= 1 for p in calibration.probabilities[pair]) and len(calibration.standard_errors[pair]) == 3
    meta = calibration.metadata
    instrument = meta["instrument"]
    assert instrument["folder"] == "dpa_edge/pretrained/classifier" and instrument["window_frames"] == 30
    assert "classifier_10f" in instrument["role"]  # the pace is scored by the other instrument
    assert meta["samples_per_point"] == 2 and meta["seeds"]["seed"] == 5
    assert meta["sampler"]["num_inference_steps"] == 2 and meta["sampler"]["overlap"] == 0
    assert meta["model"]["weights_sha256"] == weights_sha256(directory)
    assert meta["cost"]["segments_sampled"] == 2 * 3 * 2 and meta["cost"]["wall_time_s"] >= 0
    assert pair_seed(5, 1, 0, 3) == 5 + 3  # dance -> everyday, whichever classes a run covers
    assert load_calibration(load_pretrained(directory)) == calibration  # made for these weights


def test_calibrate_out_writes_elsewhere_and_bad_input_is_refused(capsys, model_dir, tmp_path):
    out = tmp_path / "c.json"
    code, _, err = run(capsys, "calibrate", "--model", model_dir, "--grid", "0,1", "--samples", 1, "--steps", 1,
                       "--classes", "dance,martial", "--out", out, "--quiet")  # fmt: skip
    assert code == 0, err
    assert Calibration.load(out).pairs == (("dance", "martial"), ("martial", "dance"))
    assert not (model_dir / CALIBRATION_FILE).exists()
    code, _, err = run(capsys, "calibrate", "--model", model_dir, "--classes", "everyday,ballet", "--out", out)
    assert code == 2 and "unknown class 'ballet'; the model's classes are: everyday, dance, martial" in err
    code, _, err = run(capsys, "calibrate", "--model", model_dir, "--grid", "0,0.5", "--out", out)
    assert code == 2 and "a calibration grid must run from 0 (the source) to 1 (the target)" in err
    code, _, err = run(capsys, "calibrate", "--model", model_dir, "--out", tmp_path / "no" / "c.json")
    assert code == 2 and "does not exist" in err


@pytest.mark.parametrize("profile", ["linear", "ease-in-out", "0,0.1,0.5,0.9,1", "0,0.5,1"])
def test_a_calibrated_transition_runs_the_inverse_response_of_the_profile(capsys, calibrated_dir, tmp_path, profile):
    out = tmp_path / "t.npz"
    code, _, err = run(capsys, *transition(calibrated_dir, out, "--profile", profile))
    assert code == 0, err
    data = np.load(out)
    values = profile if "," not in profile else tuple(float(v) for v in profile.split(","))
    progress = Calibration(GRID, {("a", "b"): RESPONSE}).progress("a", "b")
    expected = inverse_response(GRID, progress, progress_profile(values, 5, dtype=torch.float64))
    np.testing.assert_allclose(data["weights"][-1], expected.numpy(), atol=1e-6)
    assert (data["weights"] == data["weights"][-1]).all()  # a schedule: the same weights at every step
    assert str(data["method"]) == "calibrated"
    recorded = str(data["profile"])
    assert recorded == profile if "," not in profile else tuple(map(float, recorded.split(","))) == values
    assert data["weights"][-1][1] > 0.5  # the blends read as the source are skipped


def test_the_default_profile_is_linear(capsys, calibrated_dir, tmp_path):
    code, _, err = run(capsys, *transition(calibrated_dir, tmp_path / "t.npz"))
    assert code == 0, err
    data = np.load(tmp_path / "t.npz")
    assert str(data["profile"]) == "linear"
    progress = Calibration(GRID, {("a", "b"): RESPONSE}).progress("a", "b")
    np.testing.assert_allclose(data["weights"][-1], inverse_response(GRID, progress, torch.linspace(0, 1, 5)),
                               atol=1e-6)  # fmt: skip


def test_a_pace_for_a_model_without_calibration_says_how_to_make_one(capsys, model_dir, tmp_path):
    out = tmp_path / "t.npz"
    code, _, err = run(capsys, *transition(model_dir, out))
    assert code == 2
    assert f"has no calibration ({model_dir / CALIBRATION_FILE} is missing)" in err
    assert f"make one with `dpa-motion calibrate --model {model_dir}`" in err
    assert not out.exists()


@pytest.mark.parametrize("extra, message", [
    (["--profile", "fast"], "unknown progress profile 'fast'; choose one of: linear, ease-in-out"),
    (["--profile", "0,0.6,0.5,1"], r"must be non-decreasing, but value 2 (0.5) is below value 1 (0.6)"),
    (["--profile", "0.2,0.6,1"], "must run from 0 (the source) to 1 (the target), got 0.2 .. 1.0"),
    (["--profile", "0,0.6,0.9"], "must run from 0 (the source) to 1 (the target), got 0.0 .. 0.9"),
    (["--profile", "linear", "--method", "sine"], "--profile sets the pace of --method calibrated, not of --method "
                                                  "sine"),
])  # fmt: skip
def test_a_bad_profile_is_refused_before_anything_is_loaded(capsys, tmp_path, extra, message):
    out = tmp_path / "t.npz"
    code, _, err = run(capsys, *transition(tmp_path / "no-model", out, *extra))  # the model is never loaded
    assert code == 2 and message in err, err
    assert not out.exists()


def test_a_calibration_for_other_weights_or_pairs_is_refused(capsys, calibrated_dir, tmp_path):
    out = tmp_path / "t.npz"
    code, _, err = run(capsys, "transition", "--model", calibrated_dir, "--source", "everyday", "--target", "martial",
                       "--steps", 2, "--out", out, "--method", "calibrated")  # fmt: skip
    assert code == 2 and "no response for everyday -> martial; it holds: everyday -> dance" in err
    assert str(calibrated_dir / CALIBRATION_FILE) in err
    code, _, err = run(capsys, "transition", "--model", calibrated_dir, "--timeline", "everyday,dance,martial",
                       "--steps", 2, "--out", out, "--method", "calibrated")  # fmt: skip
    assert code == 2 and "paces one pair: give --source and --target, or a timeline of two classes" in err
    data = json.loads((calibrated_dir / CALIBRATION_FILE).read_text())
    data["metadata"]["model"]["weights_sha256"] = "0" * 64
    (calibrated_dir / CALIBRATION_FILE).write_text(json.dumps(data))
    code, _, err = run(capsys, *transition(calibrated_dir, out))
    assert code == 2 and "was made for other weights" in err
    assert f"calibrate again with `dpa-motion calibrate --model {calibrated_dir}`" in err
    assert not out.exists()


def test_make_guidance_needs_the_pace_of_calibrated():
    assert "calibrated" in methods.ALL_METHODS and "calibrated" not in methods.METHODS  # not an evaluated row yet
    with pytest.raises(ValueError, match="method 'calibrated' needs `pace`, the pair's calibrated schedule"):
        methods.make_guidance("calibrated")
    pace = Calibration(GRID, {("a", "b"): RESPONSE}).schedule("a", "b")
    guider = methods.make_guidance("calibrated", 1.5, stitching="copy", lam=3.0, pace=pace)
    assert (guider.config.schedule, guider.config.guidance_scale, guider.config.lam) == ("calibrated", 1.5, 3.0)


def test_the_shipped_calibration_is_the_default_models():
    motion_model = load_pretrained(DEFAULT_MODEL_DIR)
    calibration = load_calibration(motion_model)  # refused if the weights changed since it was made
    classes = motion_model.classes
    assert set(calibration.pairs) == {(s, t) for s in classes for t in classes if s != t}
    assert calibration.weights == DEFAULT_GRID and calibration.metadata["samples_per_point"] == DEFAULT_SAMPLES
    assert calibration.metadata["instrument"]["folder"] == "dpa_edge/pretrained/classifier"
    for source, target in calibration.pairs:
        response = calibration.response(source, target)
        assert float(response[-1] - response[0]) >= MIN_RESPONSE_SPAN, (source, target)


def test_another_guidance_scale_than_the_calibrations_is_said(capsys, calibrated_dir, tmp_path):
    code, _, err = run(capsys, *transition(calibrated_dir, tmp_path / "t.npz", "--guidance-scale", 3))
    assert code == 0, err
    assert "warning: " in err and "measured the response at guidance scale 2.0, the transition uses 3.0" in err
