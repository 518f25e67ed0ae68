"""Your own data end to end on small synthetic files in the public formats: AIST++ motion pickles (60 fps, Y-up,
``smpl_poses`` / ``smpl_trans`` / ``smpl_scaling``) and AMASS ``*_poses.npz`` (120 fps, Z-up) with the body-shape
files real AMASS folders hold beside them; trained through the command line with a small paper-layout model and
scored by ``dpa-motion compare`` on the model's own held-out split."""

import contextlib
import csv
import io
import json
import pickle
import shutil

import numpy as np
import pytest
import torch

from dpa_edge import cli
from dpa_edge.data import sources
from dpa_edge.data.sources import DataSpec, load_model_windows, load_split_windows
from dpa_edge.evaluation.instruments import DEFAULT_CLASSIFIER_DIR
from dpa_edge.training.train import load_training_data

TINY_PAPER = ["--config", "paper", "--num-layers", "1", "--latent-dim", "32", "--num-heads", "2", "--ff-size", "64",
              "--batch-size", "8", "--quiet", "--threads", "1"]  # fmt: skip
TINY_COMPARE = ["--num-clips", "4", "--segments", "3", "--steps", "2", "--batch-size", "2", "--threads", "1"]


def _motion(frames, fps, up, seed):
    """A smooth synthetic dance: every joint swinging at its own phase, the root drifting forward at hip height."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None] / fps
    poses = 0.25 * np.sin(2 * np.pi * rng.uniform(0.3, 1.5, 72) * t + rng.uniform(0, 2 * np.pi, 72))
    trans = np.zeros((frames, 3))
    trans[:, 0] = 0.4 * t[:, 0]
    trans[:, up] = 0.9
    return poses, trans


def write_aist(folder, code, index, seconds, seed=0, nan=False):
    """An AIST++ motion pickle: 60 fps, Y-up, the translation in the scaled units of `smpl_scaling`."""
    folder.mkdir(parents=True, exist_ok=True)
    poses, trans = _motion(round(seconds * 60), 60, up=1, seed=seed)
    if nan:
        poses[7, 5] = np.nan
    path = folder / f"{code}_sBM_cAll_d0{index}_m{code[1:]}{index}_ch0{index}.pkl"
    path.write_bytes(pickle.dumps({"smpl_poses": poses, "smpl_trans": trans * 93.0, "smpl_scaling": np.array([93.0]),
                                   "smpl_loss": 0.1}, protocol=4))  # fmt: skip
    return path


def write_amass(folder, subject, take, seconds, seed=0, width=156):
    """An AMASS SMPL-H motion (``*_poses.npz``, 120 fps, Z-up) with the subject's ``shape.npz`` beside it."""
    directory = folder / "CMU" / subject
    directory.mkdir(parents=True, exist_ok=True)
    poses, trans = _motion(round(seconds * 120), 120, up=2, seed=seed)
    full = np.concatenate([poses[:, :66], np.zeros((len(poses), width - 66))], axis=1)
    path = directory / f"{subject}_{take}_poses.npz"
    np.savez(path, poses=full, trans=trans, mocap_framerate=np.array(120.0), betas=np.zeros(16),
             gender=np.array("female"))  # fmt: skip
    np.savez(directory / "shape.npz", betas=np.zeros(16), gender=np.array("female"))
    return path


@pytest.fixture(scope="module")
def own_data(tmp_path_factory):
    """Two genres of three AIST++ sequences (one of them too short for a window) and three AMASS takes."""
    root = tmp_path_factory.mktemp("own")
    aist, amass = root / "aist", root / "amass"
    for i, (code, seconds) in enumerate([("gBR", 6.0), ("gBR", 6.5), ("gBR", 7.0), ("gPO", 6.0), ("gPO", 7.0),
                                         ("gPO", 3.0)]):  # fmt: skip
        write_aist(aist, code, i, seconds, seed=i)
    (aist / "README.txt").write_text("not a motion\n")
    for i in range(3):
        write_amass(amass, f"0{i}", "01", 6.0 + 0.5 * i, seed=10 + i)
    return aist, amass


def run_cli(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def trained(own_data, tmp_path_factory):
    """The small paper-layout model trained for 3 steps on `own_data` through the command line: (run folder, exit
    code, stdout, stderr)."""
    aist, amass = own_data
    out = tmp_path_factory.mktemp("trained") / "run"
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = cli.main([str(a) for a in ("train", *TINY_PAPER, "--steps", "3", "--aist-dir", aist, "--amass-dir",
                                          amass, "--out", out)])  # fmt: skip
    return out, code, stdout.getvalue(), stderr.getvalue()


def model_copy(trained, tmp_path):
    """A copy of the trained model's folder (each test caches its own classifiers in it)."""
    assert trained[1] == 0, trained[3]
    return shutil.copytree(trained[0] / "model", tmp_path / "model")


def test_a_small_paper_model_trains_on_both_formats_through_the_cli(own_data, trained):
    aist, amass = own_data
    out, code, stdout, err = trained
    assert code == 0, err
    # the summary table: files read and skipped, sequences and windows per class and split
    assert f"AIST++ {aist}: 6 motion files read, 1 skipped (not *.pkl named by a genre code: README.txt)" in stdout
    assert f"AMASS {amass}: 3 motion files read, 3 skipped" in stdout and "shape.npz x3" in stdout
    lines = {line.split()[0]: line.split()[1:] for line in stdout.splitlines() if line.split()}
    assert lines["class"] == ["train", "seq", "train", "win", "test", "seq", "test", "win"]
    # 6 s at 30 fps = 180 frames: (180 - 150) / 15 + 1 = 3 windows; 6.5 s: 4; 7 s: 5 (a 3 s clip gives none)
    for name, windows in (("break", 3 + 4 + 5), ("everyday", 3 + 4 + 5), ("pop", 3 + 5)):
        train_seq, train_win, test_seq, test_win = map(int, lines[name])
        assert (train_seq + test_seq, train_win + test_win) == (3, windows) and test_seq == 1
    summary = json.loads((out / "data_summary.json").read_text())
    assert summary["classes"] == ["break", "everyday", "pop"]
    counts = summary["counts"]
    assert sum(c["sequences"] for split in counts.values() for c in split.values()) == 9  # every sequence counted
    assert all(counts["test"][name]["windows"] > 0 for name in summary["classes"])  # 3 sequences: 2 / 1
    assert "1 sequence is shorter than one window (150 frames = 5 s)" in stdout and "(pop, 3.0 s)" in stdout
    assert "classes: 3 from the data (break, everyday, pop)" in stdout
    assert (out / "data_summary.txt").read_text().splitlines()[0].startswith("data: aist_amass, 3 classes")
    # the model folder records its data, so that an evaluation can cut the same windows again
    training = json.loads((out / "model" / "training.json").read_text())
    assert training["config"]["num_classes"] == 3 and training["steps"] == 3
    assert training["data"]["aist_dir"] == str(aist.resolve()) and training["data"]["window"] == 150
    assert training["command"].startswith("dpa-motion train --config paper")
    split = load_model_windows(out / "model")
    assert split.classes == ("break", "everyday", "pop")
    assert split.train.counts() == {name: counts["train"][name]["windows"] for name in split.classes}
    assert split.test.counts() == {name: counts["test"][name]["windows"] for name in split.classes}
    assert not set(split.train.clip_names) & set(split.test.clip_names)  # split by sequence
    assert split.train.local_rotations.shape[1:] == (150, 22, 3, 3)
    assert json.loads((out / "train_log.json").read_text())["history"]


def test_compare_scores_the_model_on_its_own_held_out_split_and_caches_its_classifier(own_data, trained, tmp_path,
                                                                                       capsys):
    aist, amass = own_data
    model = model_copy(trained, tmp_path)
    out = tmp_path / "compare.json"
    code, stdout, err = run_cli(capsys, "compare", "--model", model, *TINY_COMPARE, "--methods", "linear", "mdpa",
                                "--fine-classifier", "none", "--json", out)  # fmt: skip
    assert code == 0, err
    results = json.loads(out.read_text())
    assert set(results) == {"ground_truth", "methods", "config"} and set(results["methods"]) == {"linear", "mdpa"}
    assert results["ground_truth"]["num_gt"] == 4 and results["methods"]["mdpa"]["num_generated"] == 4
    config = results["config"]
    # the ground truth: the held-out split of the data the model recorded (no folder was passed)
    split = load_model_windows(model)
    assert (config["data"]["aist_dir"], config["data"]["amass_dir"]) == (str(aist.resolve()), str(amass.resolve()))
    assert config["model_dir"] == str(model) and config["gt_split"] == "held out (test)"
    assert config["held_out_windows"] == split.test.counts() == {"break": 4, "everyday": 3, "pop": 3}
    assert config["pairs"] == ["everyday->break", "everyday->pop"]
    for name, draw in config["gt_draw"].items():  # the two disjoint halves are that class's held-out windows
        assert sum(draw["pools"]) == split.test.counts()[name]
    assert "class      train seq   train win    test seq    test win" in stdout  # the data table came first
    # no shipped classifier knows these classes: one trained on the training split, cached with its accuracy
    record = json.loads((model / "classifier" / "accuracy.json").read_text())
    assert config["classifier_dir"] == str(model / "classifier") and config["classifier_reused"] is False
    assert record["held_out"] == config["classifier_held_out"] and record["data"] == config["data"]
    assert record["classes"] == ["break", "everyday", "pop"] and record["window"] == 150
    assert record["train_windows"] == sum(split.train.counts().values())
    assert sum(record["held_out"]["count"].values()) == 10
    assert f"held-out accuracy {record['held_out']['accuracy']:.3f}" in stdout
    assert not (model / "classifier_10f").exists() and "fine_classifier_dir" not in config
    # the next run reuses it
    code, stdout, err = run_cli(capsys, "compare", "--model", model, *TINY_COMPARE, "--methods", "linear",
                                "--fine-classifier", "none", "--json", out)  # fmt: skip
    assert code == 0, err
    assert f"classifier (150 frames): reusing {model / 'classifier'}" in stdout and "trained on" not in stdout
    again = json.loads(out.read_text())["config"]
    assert again["classifier_reused"] is True and again["classifier_held_out"] == record["held_out"]
    # what other commands (calibrate) share: the same cached instrument; the shipped model keeps the shipped one
    from dpa_edge.evaluation.compare import model_instrument

    instrument = model_instrument(cli.load_motion_model(model))
    assert (instrument.folder, instrument.reused, instrument.held_out) == (model / "classifier", True,
                                                                           record["held_out"])  # fmt: skip
    assert model_instrument(cli.load_motion_model(None)).folder == DEFAULT_CLASSIFIER_DIR


def test_calibrate_uses_compares_instrument_trained_on_the_models_own_data(trained, tmp_path, capsys):
    model = model_copy(trained, tmp_path)
    code, stdout, err = run_cli(capsys, "calibrate", "--model", model, "--grid", "0,1", "--samples", "1", "--steps",
                                "1", "--classes", "everyday,pop")  # fmt: skip
    assert code == 0, err
    calibration = json.loads((model / "calibration.json").read_text())
    assert calibration["metadata"]["instrument"]["classes"] == ["break", "everyday", "pop"]
    assert (model / "classifier" / "accuracy.json").is_file()  # trained on the training split, cached, shared
    assert "classifier" in calibration["metadata"]["instrument"]["folder"]
    code, _, err = run_cli(capsys, "calibrate", "--model", model, "--grid", "0,1", "--samples", "1", "--steps", "1",
                           "--aist-dir", tmp_path / "nowhere")  # fmt: skip
    assert code != 0 and "nowhere" in err and "Traceback" not in err


def test_compare_checks_the_classes_and_the_data_before_training_anything(own_data, trained, tmp_path, capsys):
    aist, amass = own_data
    model = model_copy(trained, tmp_path)
    json_out = tmp_path / "compare.json"

    def compare(*argv):
        code, stdout, err = run_cli(capsys, "compare", "--model", model, *TINY_COMPARE, "--json", json_out, *argv)
        assert code == 2 and "Traceback" not in err
        assert not (model / "classifier").exists() and not json_out.exists()  # nothing trained, nothing written
        return stdout, err

    _, err = compare("--source", "krump")
    assert "unknown source class 'krump'; the model has ['break', 'everyday', 'pop']" in err
    _, err = compare("--fine-frames", "151")
    assert "--fine-frames must be 1 .. the model's segment length 150, got 151" in err
    _, err = compare("--classifier", DEFAULT_CLASSIFIER_DIR)
    assert "does not know the class(es) ['break', 'pop']" in err and "leave --classifier out" in err
    # the same genres, but pop's two sequences give one window each: one held-out window
    few = tmp_path / "few"
    for i, (code, seconds) in enumerate([("gBR", 6.0), ("gBR", 6.5), ("gBR", 7.0), ("gPO", 5.0), ("gPO", 5.0)]):
        write_aist(few, code, i, seconds, seed=i)
    stdout, err = compare("--aist-dir", few, "--amass-dir", amass)
    assert "class 'pop' has 1 held-out window (from 1 held-out sequence; training has 1 sequence, 1 window) and " \
           "needs at least 2" in err and "Leave such a class out (--source, --target)" in err
    assert any(line.split()[:5] == ["pop", "1", "1", "1", "1"] for line in stdout.splitlines())  # the table first
    # data with other classes than the model's
    other = tmp_path / "other"
    for i, code in enumerate(("gBR", "gBR", "gKR", "gKR")):
        write_aist(other, code, i, 6.0, seed=i)
    _, err = compare("--aist-dir", other, "--amass-dir", amass)
    assert "the data gives classes ['break', 'everyday', 'krump'] but the model in" in err
    assert "was trained on ['break', 'everyday', 'pop']" in err


@pytest.mark.slow
def test_compare_end_to_end_every_method_both_instruments_and_the_optional_rows(own_data, trained, tmp_path, capsys):
    model = model_copy(trained, tmp_path)
    out = tmp_path / "compare.json"
    code, stdout, err = run_cli(capsys, "compare", "--model", model, *TINY_COMPARE, "--continuation", "--timeline",
                                "everyday,break,pop", "--share-matched", "--json", out, "--plots", tmp_path / "plots")
    assert code == 0, err
    results = json.loads(out.read_text())
    assert set(results["methods"]) == {"linear", "sigmoid", "sine", "mdpa", "mdpa-adam", "mdpa-timeline",
                                       "mdpa-continuation"}  # fmt: skip
    for name, scores in results["methods"].items():
        assert scores["num_generated"] == 4 and "fid_k" in scores
        if name != "mdpa-timeline":
            assert scores["fine"]["frames"] == 10 and "fid_k_matched" in scores
    config = results["config"]
    assert config["fine_classifier_dir"] == str(model / "classifier_10f") and config["fine_instrument_frames"] == 10
    fine = json.loads((model / "classifier_10f" / "accuracy.json").read_text())
    assert fine["window"] == 10 and fine["held_out"] == config["fine_classifier_held_out"]
    assert sum(fine["held_out"]["count"].values()) == 10 * 15  # each 150-frame held-out window cut in 15 pieces
    assert f"classifier (10 frames): trained on {fine['train_windows']} training windows" in stdout
    assert {p.name for p in (tmp_path / "plots").iterdir()} >= {"weights.png", "energy.png"}


def test_the_shipped_model_keeps_the_shipped_classifiers_and_the_embedded_held_out_split():
    from dpa_edge.data import embedded_windows
    from dpa_edge.evaluation import compare as evaluate

    args = evaluate.build_parser().parse_args([])
    loaded = cli.load_motion_model(None)
    inputs = evaluate.prepare(args, evaluate._config_from_args(args), loaded, lambda *_: None)
    assert inputs.classifier.folder == evaluate.DEFAULT_CLASSIFIER_DIR and inputs.classifier.held_out is None
    assert inputs.fine.folder == evaluate.DEFAULT_FINE_CLASSIFIER_DIR
    test = embedded_windows("test", window=loaded.model.config.seq_len)
    assert inputs.split.test.classes == test.classes == loaded.classes
    assert torch.equal(inputs.split.test.local_rotations, test.local_rotations)
    assert torch.equal(inputs.split.test.labels, test.labels)
    assert not (loaded.directory / "classifier").exists()


def test_nan_poses_are_refused_naming_the_file_and_nothing_is_written(own_data, tmp_path, capsys):
    aist, amass = own_data
    bad = tmp_path / "aist"
    for path in aist.glob("*.pkl"):
        (bad / path.name).parent.mkdir(exist_ok=True)
        (bad / path.name).write_bytes(path.read_bytes())
    broken = write_aist(bad, "gPO", 7, 6.0, nan=True)
    code, _, err = run_cli(capsys, "train", *TINY_PAPER, "--steps", "1", "--aist-dir", bad, "--amass-dir", amass,
                           "--out", tmp_path / "run")  # fmt: skip
    assert code == 2
    assert f"{broken}: `smpl_poses` holds NaN or infinite values (1 of" in err
    assert "Traceback" not in err and not (tmp_path / "run").exists()


def test_empty_folders_say_which_files_were_expected(tmp_path, capsys):
    empty, shapes = tmp_path / "empty", tmp_path / "amass"
    empty.mkdir()
    (shapes / "S1").mkdir(parents=True)
    np.savez(shapes / "S1" / "shape.npz", betas=np.zeros(16))
    np.savez(shapes / "S1" / "female_stagei.npz", betas=np.zeros(16))
    code, _, err = run_cli(capsys, "train", *TINY_PAPER, "--aist-dir", empty, "--out", tmp_path / "run")
    assert code == 2 and f"{empty}: holds no AIST++ motion files: expected *.pkl files named by a genre code" in err
    assert "found no files" in err
    code, _, err = run_cli(capsys, "train", *TINY_PAPER, "--amass-dir", shapes, "--out", tmp_path / "run")
    assert code == 2 and f"{shapes}: holds no AMASS motion files: expected *_poses.npz or *_stageii.npz" in err
    assert "found 2 other npz files (female_stagei.npz, shape.npz)" in err
    assert not (tmp_path / "run").exists()


def test_a_class_without_a_training_window_is_refused_with_the_table_first(tmp_path, capsys):
    aist, amass = tmp_path / "aist", tmp_path / "amass"
    write_aist(aist, "gBR", 0, 6.0)
    write_aist(aist, "gBR", 1, 6.0, seed=1)
    write_aist(aist, "gKR", 2, 2.5, seed=2)  # krump: one sequence, shorter than a window
    write_amass(amass, "01", "01", 6.0)
    code, stdout, err = run_cli(capsys, "train", *TINY_PAPER, "--aist-dir", aist, "--amass-dir", amass,
                                "--out", tmp_path / "run")  # fmt: skip
    assert code == 2
    assert "class 'krump' has no training window: its training sequence is shorter than one window" in err
    assert "gKR_sBM_cAll_d02_mKR2_ch02 (2.5 s)" in err and "--classes" in err
    assert any(line.split()[:2] == ["krump", "1"] for line in stdout.splitlines())  # the table came first
    assert not (tmp_path / "run").exists()


def test_held_out_gaps_subsets_of_genres_and_the_humanml3d_index(tmp_path):
    aist, amass = tmp_path / "aist", tmp_path / "amass"
    for i, code in enumerate(("gBR", "gBR", "gHO", "gWA", "gWA")):
        write_aist(aist, code, i, 6.0, seed=i)
    first = write_amass(amass, "01", "01", 8.0)
    write_amass(amass, "02", "01", 8.0, seed=1)
    lines = []
    split = load_training_data(DataSpec(dataset="aist_amass", aist_dir=aist, amass_dir=amass, window=150, stride=15),
                               lines.append)  # fmt: skip
    assert split.classes == ("break", "everyday", "house", "waack")
    # two sequences split 1 / 1; house has one sequence, so nothing of it is held out
    assert split.summary.counts["test"]["break"]["sequences"] == 1
    assert "warning: class 'house' has no held-out window (all its 1 sequences are in training" in "\n".join(lines)

    # a subset of the genres, without a config file
    subset = load_split_windows(DataSpec(dataset="aist_amass", aist_dir=aist, amass_dir=amass, window=150, stride=15,
                                         classes=("waack", "everyday")))  # fmt: skip
    assert subset.classes == ("everyday", "waack")
    with pytest.raises(ValueError, match=r"names \['krump'\], which the data does not have; its classes are"):
        load_split_windows(DataSpec(dataset="aist_amass", aist_dir=aist, classes=("krump",), window=150, stride=15))

    # HumanML3D's index: AMASS subsequences (HumanAct12 rows counted as left out)
    index = tmp_path / "index.csv"
    with index.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["source_path", "start_frame", "end_frame", "new_name"])
        writer.writerow([f"./pose_data/CMU/01/{first.stem}.npy", 0, 120, "000001.npy"])  # 6 s at 20 fps
        writer.writerow(["./pose_data/humanact12/humanact12/P01G01R01F0069T0143A0102.npy", 0, 40, "000002.npy"])
    spec = DataSpec(dataset="aist_amass", amass_dir=amass, humanml3d_index=index, window=150, stride=15)
    humanml = load_split_windows(spec)
    assert humanml.classes == ("everyday",) and set(humanml.train.clip_names) == {"000001"}
    assert humanml.summary.files[0].line() == (f"HumanML3D {index}: 1 rows read, 1 skipped (HumanAct12 rows, "
                                               "not in AMASS)")
    with pytest.raises(FileNotFoundError, match=r"row '000001.npy' names .* but .*01_01_poses.npz does not exist"):
        load_split_windows(DataSpec(dataset="aist_amass", amass_dir=aist, humanml3d_index=index, window=150))
    with pytest.raises(ValueError, match="`humanml3d_index` selects subsequences of AMASS files: it needs `amass_dir`"):
        DataSpec(dataset="aist_amass", aist_dir=aist, humanml3d_index=index)


def test_train_options_cover_every_setting_and_say_each_presets_value(own_data, tmp_path, capsys):
    from dataclasses import fields

    from dpa_edge.training.command import build_parser, config_from_args
    from dpa_edge.training.train import TrainConfig

    parser = build_parser()
    assert parser.format_usage().startswith("usage: dpa-motion train")
    help_text = " ".join(parser.format_help().split())
    for spec in fields(TrainConfig):
        assert f"--{spec.name.replace('_', '-')}" in help_text
    helps = {action.dest: action.help for action in parser._actions}
    assert helps["class_balance"].endswith("epoch permutations [presets: default on, paper off]")
    assert helps["num_classes"].endswith("[presets: default auto, paper auto]")
    args = parser.parse_args(["--config", "paper", "--out", "x", "--epochs", "3", "--num-classes", "4", "--no-mirror",
                              "--adan-betas", "0.1", "0.2", "0.3", "--lr", "1e-3", "--mixed-precision", "bf16"])
    config = config_from_args(args)
    assert (config.epochs, config.max_steps, config.num_classes) == (3, None, 4)  # --epochs alone clears max_steps
    assert config.adan_betas == (0.1, 0.2, 0.3) and config.learning_rate == 1e-3 and config.mixed_precision == "bf16"
    assert config_from_args(parser.parse_args(["--out", "x", "--steps", "5", "--epochs", "2"])).max_steps == 5
    notes = []
    switched = config_from_args(parser.parse_args(["--out", "x", "--aist-dir", "a"]), notes.append)
    assert switched.dataset == "aist_amass" and "dataset aist_amass" in notes[0]
    with pytest.raises(ValueError, match="--dataset embedded reads no folders"):
        config_from_args(parser.parse_args(["--out", "x", "--dataset", "embedded", "--aist-dir", "a"]))
    # a class count the data does not have is refused, listing the data's classes
    aist, amass = own_data
    code, _, err = run_cli(capsys, "train", *TINY_PAPER, "--num-classes", "11", "--aist-dir", aist, "--amass-dir",
                           amass, "--out", tmp_path / "run")  # fmt: skip
    assert code == 2 and "`num_classes` is 11 but the data has 3 classes ['break', 'everyday', 'pop']" in err
    assert not (tmp_path / "run").exists()


def test_a_non_finite_loss_stops_the_run_naming_the_step_and_the_clips(own_data, tmp_path, capsys):
    aist, amass = own_data
    out = tmp_path / "run"
    code, _, err = run_cli(capsys, "train", *TINY_PAPER, "--steps", "6", "--optimizer", "adamw", "--lr", "1e30",
                           "--checkpoint-every", "1", "--aist-dir", aist, "--amass-dir", amass, "--out", out)
    assert code == 1 and "dpa-motion train: error: the loss is not finite at step " in err
    step = int(err.split("not finite at step ")[1].split()[0])
    assert 2 <= step <= 6 and f"the checkpoint of step {step - 1} in {out} is kept" in err
    assert "CMU/0" in err or "_sBM_cAll_" in err  # the batch's clips are named
    assert "Traceback" not in err and not (out / "model").exists()


def test_bf16_mixed_precision_trains_on_the_cpu(own_data, tmp_path, capsys, monkeypatch):
    import dpa_edge.training.train as training

    seen = []

    class Recording(training.DanceDecoder):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.final_layer.register_forward_hook(lambda module, inputs, output: seen.append(output.dtype))

    monkeypatch.setattr(training, "DanceDecoder", Recording)
    aist, amass = own_data
    out = tmp_path / "run"
    code, _, err = run_cli(capsys, "train", *TINY_PAPER, "--steps", "2", "--mixed-precision", "bf16",
                           "--aist-dir", aist, "--amass-dir", amass, "--out", out)  # fmt: skip
    assert code == 0, err
    assert seen == [torch.bfloat16, torch.bfloat16]  # both steps ran under bf16 autocast
    weights = training.load_model_with_normalizer(out / "model")[0]
    assert all(p.dtype == torch.float32 for p in weights.parameters())  # the weights stay float32
    training = json.loads((out / "model" / "training.json").read_text())
    assert training["mixed_precision"] == "bf16" and np.isfinite(training["final_losses"]["total"])
    if not torch.cuda.is_available():
        code, _, err = run_cli(capsys, "train", *TINY_PAPER, "--mixed-precision", "fp16", "--aist-dir", aist,
                               "--out", tmp_path / "fp16")  # fmt: skip
        assert code == 2 and "'fp16' needs a GPU" in err and "use 'bf16' or 'no'" in err


def test_a_model_without_a_data_record_needs_its_folders(tmp_path):
    model = tmp_path / "model"
    model.mkdir()
    (model / "training.json").write_text(json.dumps({"config": {"dataset": "aist_amass", "window": 150, "stride": 15}}))
    with pytest.raises(ValueError, match="does not record where the model's data is"):
        sources.model_data_spec(model)
    spec = sources.model_data_spec(model, aist_dir="a")
    assert (spec.dataset, spec.aist_dir, spec.window) == ("aist_amass", "a", 150)


@pytest.mark.slow
def test_two_cpu_processes_share_one_run(own_data, tmp_path):
    import os
    import subprocess
    import sys

    aist, amass = own_data
    out = tmp_path / "run"
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "-m", "dpa_edge.training.train",
               *TINY_PAPER, "--steps", "2", "--aist-dir", str(aist), "--amass-dir", str(amass), "--out", str(out)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.count("class      train seq") == 1 and done.stdout.count("completed at step 2") == 1
    assert json.loads((out / "model" / "training.json").read_text())["num_processes"] == 2


def test_a_resumed_run_must_read_the_same_data(own_data, tmp_path, capsys):
    aist, amass = own_data
    out = tmp_path / "run"
    data = ["--aist-dir", aist, "--amass-dir", amass, "--out", out]
    assert run_cli(capsys, "train", *TINY_PAPER, "--steps", "1", *data)[0] == 0
    code, _, err = run_cli(capsys, "train", *TINY_PAPER, "--steps", "2", "--resume", "--classes", "break,everyday",
                           *data)  # fmt: skip
    assert code == 2 and "cannot resume: the checkpoint was trained on classes ['break', 'everyday', 'pop']" in err
    code, stdout, err = run_cli(capsys, "train", *TINY_PAPER, "--steps", "2", "--resume", *data)
    assert code == 0 and "completed at step 2" in stdout, err


def test_the_gpu_smoke_test_runs_on_a_cpu_and_records_each_runs_figures(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu_smoke.py"
    out, work = tmp_path / "smoke.json", tmp_path / "work"
    # fp16 (a GPU's) and 3 processes (not a divisor of the batch of 4) are skipped: one run trains
    command = [sys.executable, str(script), "--cpu", "--tiny", "--steps", "2", "--batch-size", "4", "--threads", "1",
               "--precision", "bf16", "fp16", "--processes", "1", "3", "--out", str(out), "--keep", str(work)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(out.read_text())
    assert (report["device"], report["gpus"], report["steps"], report["batch_size"]) == ("cpu", 0, 2, 4)
    runs = {(r["precision"], r["processes"]): r for r in report["runs"]}
    assert set(runs) == {("bf16", 1), ("fp16", 1), ("bf16", 3), ("fp16", 3)}
    run = runs["bf16", 1]
    assert (run["status"], run["device"], run["launcher"], run["steps"], run["timed_steps"]) == ("ok", "cpu", "python",
                                                                                                2, 1)  # fmt: skip
    assert run["seconds_per_step"] > 0 and run["startup_s"] > 0 and run["peak_rss_mb"] > 0
    assert run["peak_gpu_mb"] is None and run["loss_finite"] and np.isfinite(run["last_loss"])
    assert run["train_windows"] >= 4  # the synthetic data holds a full batch
    # the checkpoint: model, EMA and Adan's four tensors, float32: 24 bytes per parameter, plus a little
    assert 24 * run["parameters"] <= run["checkpoint_bytes"] <= 24 * run["parameters"] * 1.1 + 300_000
    assert 4 * run["parameters"] <= run["model_bytes"] <= 4 * run["parameters"] + 300_000
    training = json.loads((work / "runs" / "bf16_1p" / "model" / "training.json").read_text())
    assert training["mixed_precision"] == "bf16" and training["steps"] == 2 and training["config"]["window"] == 150
    assert "4 motion files read, 4 skipped" in done.stdout and "shape.npz x4" in done.stdout  # its AMASS folder
    assert runs["fp16", 1]["status"] == "skipped" and "fp16 needs a GPU" in runs["fp16", 1]["note"]
    assert runs["bf16", 3]["status"] == "skipped" and "does not divide into 3 processes" in runs["bf16", 3]["note"]
    assert "s/step" in done.stdout and "skipped: fp16 needs a GPU" in done.stdout  # the table and its notes
