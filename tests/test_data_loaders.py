import csv
import math
import pickle

import numpy as np
import pytest
import torch

from dpa_edge.data import loaders
from dpa_edge.model.rotations import axis_angle_to_matrix
from dpa_edge.model.skeleton import y_up_to_z_up


def _aist_arrays(frames=120, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "smpl_poses": rng.normal(scale=0.3, size=(frames, 72)),
        "smpl_trans": rng.normal(size=(frames, 3)) * 50.0,
        "smpl_scaling": np.array([50.0]),
        "smpl_loss": 0.5,
    }


def _write_pickle(path, data):
    path.write_bytes(pickle.dumps(data, protocol=4))
    return path


def test_aist_motion_is_decimated_scaled_and_turned_z_up(tmp_path):
    data = _aist_arrays()
    path = _write_pickle(tmp_path / "gBR_sBM_cAll_d04_mBR0_ch01.pkl", data)
    clip = loaders.load_aist_motion(path)
    assert clip.label == "break" and clip.fps == 30 and clip.num_frames == 60
    expected = axis_angle_to_matrix(torch.from_numpy(data["smpl_poses"][::2].reshape(60, 24, 3)))[:, :22]
    root = torch.from_numpy(data["smpl_trans"][::2] / 50.0)
    expected, root = y_up_to_z_up(expected, root)
    torch.testing.assert_close(clip.local_rotations, expected.float(), atol=1e-6, rtol=0)
    torch.testing.assert_close(clip.root_positions, root.float(), atol=1e-5, rtol=0)


def test_aist_folder_genres(tmp_path):
    for name in ("gJB_sFM_cAll_d09_mJB1_ch05.pkl", "gWA_sBM_cAll_d25_mWA0_ch01.pkl"):
        # A numpy scalar scaling (pickled through numpy's `scalar`) is accepted too.
        _write_pickle(tmp_path / name, dict(_aist_arrays(frames=4), smpl_scaling=np.float64(2.0)))
    assert [c.label for c in loaders.load_aist(tmp_path)] == ["ballet_jazz", "waack"]
    assert len(loaders.AIST_GENRES) == 10


class _Exploit:
    def __reduce__(self):
        return (print, ("this must never run",))


def test_pickles_with_code_are_refused(tmp_path, capsys):
    path = _write_pickle(tmp_path / "gBR_x.pkl", {"smpl_poses": _Exploit()})
    with pytest.raises(ValueError, match="refusing to load builtins.print"):
        loaders.load_aist_motion(path)
    assert "never run" not in capsys.readouterr().out


@pytest.mark.parametrize(
    ("name", "data", "message"),
    [
        ("gBR_a.pkl", {"smpl_poses": np.zeros((2, 72)), "smpl_trans": np.zeros((2, 3))}, "missing key 'smpl_scaling'"),
        ("gXX_a.pkl", _aist_arrays(frames=2), "genre code"),
        ("gBR_b.pkl", [1, 2], "holds a dict"),
        ("gBR_c.pkl", dict(_aist_arrays(frames=2), smpl_scaling=np.array([0.0])),
         "`smpl_scaling` must be a positive finite number"),
    ],
)
def test_aist_errors(tmp_path, name, data, message):
    path = _write_pickle(tmp_path / name, data)
    with pytest.raises(ValueError, match=message):
        loaders.load_aist_motion(path)


def test_missing_files_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="gBR_none.pkl"):
        loaders.load_aist_motion(tmp_path / "gBR_none.pkl")
    with pytest.raises(FileNotFoundError, match="none.npz"):
        loaders.load_amass_motion(tmp_path / "none.npz")
    with pytest.raises(FileNotFoundError, match="index.csv"):
        loaders.read_humanml3d_index(tmp_path / "index.csv")


def _write_amass(path, frames=240, width=156, rate_key="mocap_framerate", rate=120.0, seed=0):
    rng = np.random.default_rng(seed)
    arrays = {"poses": rng.normal(scale=0.3, size=(frames, width)), "trans": rng.normal(size=(frames, 3))}
    if rate_key:
        arrays[rate_key] = np.array(rate)
    arrays["gender"] = np.array("female")
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)
    return arrays


@pytest.mark.parametrize(("width", "rate_key"), [(156, "mocap_framerate"), (165, "mocap_frame_rate")])
def test_amass_motion_body_joints_at_30_fps(tmp_path, width, rate_key):
    arrays = _write_amass(tmp_path / "s1.npz", width=width, rate_key=rate_key)
    clip = loaders.load_amass_motion(tmp_path / "s1.npz")
    assert clip.label == "everyday" and clip.num_frames == 60
    expected = axis_angle_to_matrix(torch.from_numpy(arrays["poses"][::4, :66].reshape(60, 22, 3)))
    torch.testing.assert_close(clip.local_rotations, expected.float(), atol=1e-6, rtol=0)
    torch.testing.assert_close(clip.root_positions, torch.from_numpy(arrays["trans"][::4]).float())


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"rate_key": None}, "missing key 'mocap_framerate'"),
        ({"width": 72}, r"`poses` must be \(T, 156 or 165\), got \(240, 72\)"),
        ({"rate": 0.0}, "positive finite frame rate"),
        ({"rate": math.nan}, "positive finite frame rate"),
    ],
)
def test_amass_errors(tmp_path, kwargs, message):
    _write_amass(tmp_path / "bad.npz", **kwargs)
    with pytest.raises(ValueError, match=message):
        loaders.load_amass_motion(tmp_path / "bad.npz")


def test_amass_without_trans_names_the_key(tmp_path):
    np.savez(tmp_path / "no_trans.npz", poses=np.zeros((4, 156)), mocap_framerate=np.array(60.0))
    with pytest.raises(ValueError, match="missing key 'trans'"):
        loaders.load_amass_motion(tmp_path / "no_trans.npz")


def test_humanml3d_index_selects_trimmed_subsequences(tmp_path):
    amass = tmp_path / "amass"
    arrays = _write_amass(amass / "MPI_HDM05" / "dg" / "HDM_dg_01_poses.npz", frames=600, rate=60.0)
    _write_amass(amass / "CMU" / "01" / "01_01_poses.npz", frames=200, rate=120.0, seed=1)
    index = tmp_path / "index.csv"
    with index.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["source_path", "start_frame", "end_frame", "new_name"])
        writer.writerow(["./pose_data/MPI_HDM05/dg/HDM_dg_01_poses.npy", 10, 50, "000001.npy"])
        writer.writerow(["./pose_data/humanact12/humanact12/P01G01R01F0069T0143A0102.npy", 0, 40, "000002.npy"])
        writer.writerow(["./pose_data/CMU/01/01_01_poses.npy", 0, 20, "000003.npy"])
    rows = loaders.read_humanml3d_index(index)
    assert [r["new_name"] for r in rows] == ["000001.npy", "000003.npy"]  # HumanAct12 is not in AMASS
    clips = loaders.load_humanml3d(index, amass)
    assert [c.name for c in clips] == ["000001", "000003"]
    # 60 fps: step 3; the 3 s trim is 60 frames at 20 fps: source frames (60 + 10) * 3 to (60 + 50) * 3.
    assert clips[0].num_frames == 60
    torch.testing.assert_close(clips[0].root_positions[0], torch.from_numpy(arrays["trans"][210]).float())
    assert clips[1].num_frames == 30 and clips[1].source.endswith("[0:120]")


def test_humanml3d_index_needs_its_columns(tmp_path):
    index = tmp_path / "index.csv"
    index.write_text("source_path,start_frame,new_name\nx,0,a.npy\n")
    with pytest.raises(ValueError, match="missing column 'end_frame'"):
        loaders.read_humanml3d_index(index)


def test_aist_folder_reads_motion_files_only_and_counts_the_others(tmp_path, caplog):
    import logging

    for name in ("gBR_sBM_cAll_d04_mBR0_ch01.pkl", "gHO_sBM_cAll_d19_mHO0_ch02.pkl"):
        _write_pickle(tmp_path / name, _aist_arrays(frames=4))
    _write_pickle(tmp_path / "cameras.pkl", {"not": "a motion"})
    (tmp_path / "ignore_list.txt").write_text("gBR_sBM_cAll_d04_mBR0_ch02\n")
    (tmp_path / "keypoints3d").mkdir()
    found = loaders.find_aist_motions(tmp_path)
    assert [p.name for p in found.motions] == ["gBR_sBM_cAll_d04_mBR0_ch01.pkl", "gHO_sBM_cAll_d19_mHO0_ch02.pkl"]
    assert [p.name for p in found.skipped] == ["cameras.pkl", "ignore_list.txt"]
    with caplog.at_level(logging.WARNING, logger="dpa_edge.data.loaders"):
        clips = loaders.load_aist(tmp_path)
    assert [c.label for c in clips] == ["break", "house"]
    assert "read 2 AIST++ motion files, skipped 2 other files (cameras.pkl, ignore_list.txt)" in caplog.text


def test_folders_without_motion_files_say_what_was_expected(tmp_path):
    (tmp_path / "motions").mkdir()
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(ValueError, match=r"holds no AIST\+\+ motion files: expected \*\.pkl files named by a genre "
                                         r"code .* found 1 other files \(notes\.txt\); it has a motions/ subfolder"):
        loaders.load_aist(tmp_path)
    np.savez(tmp_path / "motions" / "shape.npz", betas=np.zeros(16))
    with pytest.raises(ValueError, match=r"holds no AMASS motion files: expected \*_poses\.npz or \*_stageii\.npz "
                                         r"\(SMPL-H, SMPL-X\) in it or its subfolders, found 1 other npz files "
                                         r"\(shape\.npz\)"):
        loaders.load_amass(tmp_path)
    with pytest.raises(FileNotFoundError, match="AMASS folder not found"):
        loaders.load_amass(tmp_path / "none")
