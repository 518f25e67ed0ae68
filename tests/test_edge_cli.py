"""`dpa-motion` through its `main` (in process) and once through the installed entry point."""

import shutil
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from edge_helpers import run
from test_edge_export import CLASSES

from dpa_edge import cli
from dpa_edge.io import save
from dpa_edge.io.export import SUPPORTED_EXTENSIONS
from dpa_edge.model import pretrained


def transition_args(model_dir, out, **overrides):
    options = {"--source": "everyday", "--target": "dance", "--segments": 2, "--steps": 2, "--model": model_dir,
               "--out": out, **overrides}
    return ["transition", "--quiet", *[str(x) for item in options.items() for x in item]]


def test_classes_prints_one_name_per_line(capsys, model_dir):
    code, out, _ = run(capsys, "classes", "--model", model_dir)
    assert code == 0
    assert out.splitlines() == CLASSES


def test_entry_point_is_installed(model_dir):
    script = Path(sys.executable).with_name("dpa-motion")
    command = [str(script)] if script.exists() else [shutil.which("dpa-motion")]
    done = subprocess.run([*command, "classes", "--model", str(model_dir)], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == CLASSES


def test_transition_writes_the_file(capsys, model_dir, tmp_path):
    out = tmp_path / "sub" / "t.npz"
    code, _, err = run(capsys, *transition_args(model_dir, out, **{"--method": "sine"}))
    assert code == 0, err
    data = np.load(out)
    assert str(data["method"]) == "sine" and data["weights"].shape == (2, 2)
    assert [p.name for p in out.parent.iterdir()] == ["t.npz"]  # no temporary left


def test_transition_stitching_option_reaches_the_sampler(capsys, model_dir, tmp_path):
    outputs = {}
    for mode in ("copy", "average", "crossfade", None):
        out = tmp_path / f"{mode}.npz"
        options = {"--segments": 3} if mode is None else {"--segments": 3, "--stitching": mode}
        code, _, err = run(capsys, *transition_args(model_dir, out, **options))
        assert code == 0, err
        outputs[mode] = np.load(out)["features"]
        assert str(np.load(out)["stitching"]) == (mode or "crossfade")
    assert not np.allclose(outputs["copy"], outputs["average"])
    assert not np.allclose(outputs["copy"], outputs["crossfade"])
    np.testing.assert_array_equal(outputs[None], outputs["crossfade"])  # the default
    code, _, err = run(capsys, *transition_args(model_dir, tmp_path / "x.npz", **{"--stitching": "blend"}))
    assert code == 2 and "invalid choice: 'blend'" in err


def test_stream_writes_the_whole_sequence_and_a_full_window_is_the_unstreamed_run(capsys, model_dir, tmp_path):
    code, _, err = run(capsys, *transition_args(model_dir, tmp_path / "s.npz", **{"--segments": 4, "--stream": 2}))
    assert code == 0, err
    streamed = np.load(tmp_path / "s.npz")
    code, _, err = run(capsys, *transition_args(model_dir, tmp_path / "u.npz", **{"--segments": 4}))
    assert code == 0, err
    whole = np.load(tmp_path / "u.npz")
    assert streamed["features"].shape == whole["features"].shape  # L + (K-1)(L-o) frames either way
    assert streamed["weights"].shape == (2, 4) and int(streamed["window_segments"]) == 2
    assert "energy" not in streamed and "energy" in whole  # a streamed run has no whole-run records
    assert streamed["weights"][:, 0].tolist() == [0.0, 0.0] and streamed["weights"][:, -1].tolist() == [1.0, 1.0]
    assert not np.allclose(streamed["features"], whole["features"])  # windows of 2 see less than the whole run
    code, _, err = run(capsys, *transition_args(model_dir, tmp_path / "w.npz", **{"--segments": 4, "--stream": 4}))
    assert code == 0, err
    np.testing.assert_array_equal(np.load(tmp_path / "w.npz")["features"], whole["features"])


def test_trust_region_option_holds_the_weights_near_the_ramp(capsys, model_dir, tmp_path):
    weights = {}
    for radius in ("0.05", "0"):
        out = tmp_path / f"r{radius}.npz"
        code, _, err = run(capsys, *transition_args(model_dir, out, **{"--segments": 6, "--trust-region": radius}))
        assert code == 0, err
        data = np.load(out)
        assert str(data["trust_region"]) == ("0.05" if radius == "0.05" else "none")
        weights[radius] = data["weights"]
    ramp = np.linspace(0, 1, 6)
    assert np.abs(weights["0.05"] - ramp).max() <= 0.05 + 1e-6
    assert not np.allclose(weights["0.05"], weights["0"])


def test_mp4_without_ffmpeg_falls_back_to_gif_and_says_so(capsys, model_dir, tmp_path, monkeypatch):
    monkeypatch.setattr(save, "mp4_available", lambda: False)
    code, _, err = run(capsys, *transition_args(model_dir, tmp_path / "t.mp4"))
    assert code == 0, err
    assert "writing a GIF instead" in err
    assert [p.name for p in tmp_path.iterdir()] == ["t.gif"]


BAD_INPUTS = {
    "unknown class": ({"--target": "tango"}, ["unknown class 'tango'", "everyday, dance, martial"]),
    "one segment": ({"--segments": 1}, ["--segments must be at least 2"]),
    "zero steps": ({"--steps": 0}, ["--steps must be at least 1"]),
    "unknown method": ({"--method": "cubic"}, ["unknown method 'cubic'", "mdpa, mdpa-adam, linear, sigmoid, sine"]),
    "stream window of 1": ({"--stream": 1}, ["--stream must be at least 2 segments per window, got 1"]),
    "stream commit too large": ({"--stream": 2, "--commit": 2}, ["--commit must be between 1 and --stream - 1 = 1"]),
    "stream a continuation": ({"--stream": 2, "--continue-from": "OUT/clip.npz"}, ["--stream cannot continue a clip"]),
    "unknown extension": ({"--out": "OUT/t.fbx"}, ["unsupported output file", ", ".join(SUPPORTED_EXTENSIONS)]),
    "missing model": ({"--model": "MISSING"}, ["model directory", "does not exist"]),
    "corrupt model": ({"--model": "CORRUPT"}, ["CORRUPT", "corrupt or incomplete", "config.json"]),
    "incomplete model": ({"--model": "EMPTY"}, ["EMPTY", "is not a dpa_edge model directory", "config.json"]),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_fails_with_a_message_and_no_file(capsys, model_dir, tmp_path, case):
    overrides, messages = BAD_INPUTS[case]
    corrupt = tmp_path / "CORRUPT"
    shutil.copytree(model_dir, corrupt)
    (corrupt / "config.json").write_text("{not json")
    (tmp_path / "EMPTY").mkdir()
    out_dir = tmp_path / "OUT"
    out_dir.mkdir()
    resolved = {k: str(v).replace("OUT", str(out_dir)).replace("MISSING", str(tmp_path / "nope"))
                .replace("CORRUPT", str(corrupt)).replace("EMPTY", str(tmp_path / "EMPTY"))
                for k, v in overrides.items()}  # fmt: skip
    code, out, err = run(capsys, *transition_args(model_dir, out_dir / "t.npz", **resolved))
    assert code != 0
    assert "Traceback" not in err and err.startswith("dpa-motion: error: ")
    for message in messages:
        assert message in err
    assert list(out_dir.iterdir()) == []


def test_classes_with_a_missing_model_names_it(capsys, tmp_path):
    code, _, err = run(capsys, "classes", "--model", tmp_path / "nope")
    assert code == 2 and str(tmp_path / "nope") in err


def test_malformed_option_returns_argparse_code(capsys, model_dir, tmp_path):
    code, _, err = run(capsys, *transition_args(model_dir, tmp_path / "t.npz", **{"--steps": "many"}))
    assert code == 2 and "invalid int value" in err
    code, _, err = run(capsys, *transition_args(model_dir, tmp_path / "t.npz", **{"--trust-region": "nan"}))
    assert code == 2 and "argument --trust-region: must be a finite number, got 'nan'" in err
    assert not (tmp_path / "t.npz").exists()


def test_delegated_subcommands_get_their_arguments(capsys, monkeypatch):
    seen = []
    fake = types.ModuleType("fake_train")
    fake.main = lambda argv: seen.append(argv) or 0
    monkeypatch.setitem(sys.modules, "fake_train", fake)
    monkeypatch.setitem(cli.DELEGATED, "train", "fake_train")
    code, _, _ = run(capsys, "train", "--steps", "3")
    assert code == 0 and seen == [["--steps", "3"]]


def test_a_missing_delegated_module_is_reported(capsys, monkeypatch):
    monkeypatch.setitem(cli.DELEGATED, "compare", "dpa_edge.not_a_module")
    code, _, err = run(capsys, "compare")
    assert code == 2 and "`dpa-motion compare` is not available" in err and "Traceback" not in err


def test_demo_quick_writes_every_file(capsys, model_dir, tmp_path):
    out = tmp_path / "demo"
    code, stdout, err = run(capsys, "demo", "--quick", "--quiet", "--model", model_dir, "--out", out)
    assert code == 0, err
    names = {p.name for p in out.iterdir()}
    video = "transition.mp4" if cli.mp4_available() else "transition.gif"
    expected = {video, "frame_strip.png", "weights.png", "energy.png", "seams.png", "view.html"}
    expected |= {f"everyday_to_dance_{m}{e}" for m in ("mdpa", "sine") for e in (".npz", ".bvh", ".pkl")}
    assert names == expected
    assert "M-DPA" in stdout and "Sine" in stdout and "objective" in stdout and str(out.resolve()) in stdout
    assert str((out / "view.html").resolve()) in stdout and (out / "seams.png").stat().st_size > 10_000


def test_a_missing_default_model_says_what_to_do(capsys, monkeypatch, tmp_path):
    monkeypatch.setattr(pretrained, "DEFAULT_MODEL_DIR", tmp_path / "default")
    code, _, err = run(capsys, "classes")
    assert code == 2 and "the shipped model is missing" in err and "--model DIR" in err


def test_help_lists_every_subcommand(capsys):
    code, out, _ = run(capsys, "--help")
    assert code == 0
    for command in ("classes", "transition", "compare", "train", "demo", "view"):
        assert command in out
