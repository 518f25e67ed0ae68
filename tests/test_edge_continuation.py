"""Continuing a motion clip: the clip readers and ``dpa-motion transition --continue-from`` with a tiny model."""

import pickle
from collections import OrderedDict

import numpy as np
import pytest
import torch
from test_edge_export import make_tiny_model_dir

from dpa_edge import MinMaxNormalizer, cli
from dpa_edge.generation.continuation import Clip, clip_features, clip_known_frames, continue_clip, read_clip
from dpa_edge.io.export import bvh_text, smpl_pickle_arrays
from dpa_edge.model.assembly import AssembledMotion
from dpa_edge.model.representation import feature_dim
from dpa_edge.model.rotations import axis_angle_to_matrix
from dpa_edge.model.skeleton import SMPL_22, Skeleton, forward_kinematics, z_up_to_y_up

L = 12  # the tiny model's segment length: the clip's last 12 frames are known


@pytest.fixture(scope="module")
def model_dirs(tmp_path_factory):
    absolute = make_tiny_model_dir(tmp_path_factory.mktemp("absolute"))
    velocity = make_tiny_model_dir(tmp_path_factory.mktemp("velocity"))
    MinMaxNormalizer.fit(torch.randn(4, L, feature_dim(22)), root_velocity=True).save_pretrained(velocity)
    return {"absolute": absolute, "velocity": velocity}


@pytest.fixture(scope="module")
def clips(model_dirs, tmp_path_factory):
    """A 3-segment transition of each model, written by our exporter as .npz, .bvh and .pkl."""
    out = tmp_path_factory.mktemp("clips")
    for name, directory in model_dirs.items():
        for extension in (".npz", ".bvh", ".pkl"):
            assert cli.main(transition_args(directory, out / f"{name}{extension}", segments=3)) == 0
    return out


def transition_args(model_dir, out, segments=2, *extra):
    return ["transition", "--quiet", "--source", "everyday", "--target", "dance", "--segments", str(segments),
            "--steps", "2", "--model", str(model_dir), "--out", str(out), *map(str, extra)]


@pytest.mark.parametrize("model, extension", [("absolute", ".npz"), ("absolute", ".bvh"), ("absolute", ".pkl"),
                                              ("velocity", ".npz")])
def test_the_output_starts_with_the_clips_last_frames(capsys, model_dirs, clips, tmp_path, model, extension):
    out = tmp_path / "continued.npz"
    code = cli.main(transition_args(model_dirs[model], out, 3, "--continue-from", clips / f"{model}{extension}"))
    assert code == 0, capsys.readouterr().err
    clip, continued = np.load(clips / f"{model}.npz"), np.load(out)
    assert continued["joints"].shape == (L + 2 * (L // 2), 22, 3)
    np.testing.assert_allclose(continued["joints"][:L], clip["joints"][-L:], atol=1e-4)  # on the clip's root path
    assert int(continued["known_frames"]) == L and str(continued["continued_from"]).endswith(f"{model}{extension}")
    assert int(continued["continuation_blend_frames"]) == L // 2  # the residual fades over the sampler's overlap
    assert not np.allclose(continued["joints"][L:], continued["joints"][L - 1], atol=1e-3)  # then it moves on


def test_a_clip_shorter_than_a_segment_is_known_in_full(capsys, model_dirs, tmp_path):
    motion = np.load(make_clip_npz(tmp_path / "short.npz", frames=5))
    out = tmp_path / "out.npz"
    assert cli.main(transition_args(model_dirs["absolute"], out, 2, "--continue-from", tmp_path / "short.npz")) == 0
    continued = np.load(out)
    np.testing.assert_allclose(continued["joints"][:5], motion["joints"], atol=1e-4)
    assert int(continued["known_frames"]) == 5


def make_clip_npz(path, frames, fps=30):
    """A smooth synthetic 22-joint clip in the export layout (rotations, root, joints, fps)."""
    g = torch.Generator().manual_seed(0)
    angles = torch.cumsum(0.05 * torch.randn(frames, 22, 3, generator=g), dim=0)
    rotations = axis_angle_to_matrix(angles)
    root = torch.stack([torch.linspace(0, 1, frames), torch.zeros(frames), torch.full((frames,), 0.9)], dim=-1)
    np.savez(path, rotations=rotations.numpy(), root=root.numpy(), fps=np.asarray(fps),
             joints=forward_kinematics(rotations, root).numpy())
    return path


def test_readers_agree_across_formats_and_frames(clips, tmp_path):
    npz, bvh, pkl = (read_clip(clips / f"absolute{e}") for e in (".npz", ".bvh", ".pkl"))
    joints = forward_kinematics(npz.rotations, npz.root)
    for clip in (bvh, pkl):
        torch.testing.assert_close(forward_kinematics(clip.rotations[:, :22], clip.root), joints, atol=1e-4, rtol=0)
    # AIST++'s raw layout: Y-up, 60 fps, root scaled by smpl_scaling
    rotations, root = z_up_to_y_up(npz.rotations, npz.root)
    arrays = smpl_pickle_arrays(AssembledMotion(torch.zeros(1), rotations, root, joints))
    aist = {"smpl_poses": np.repeat(arrays["smpl_poses"], 2, axis=0), "smpl_scaling": np.array([2.0]),
            "smpl_trans": np.repeat(arrays["smpl_trans"], 2, axis=0) * 2.0}
    with open(tmp_path / "aist.pkl", "wb") as handle:
        pickle.dump(aist, handle, protocol=4)
    clip = read_clip(tmp_path / "aist.pkl")
    torch.testing.assert_close(forward_kinematics(clip.rotations[:, :22], clip.root), joints, atol=1e-4, rtol=0)
    # a BVH in centimetres (offsets and root x 100) reads back in metres
    motion = AssembledMotion(torch.zeros(1), npz.rotations, npz.root * 100, joints)
    centimetres = Skeleton(SMPL_22.names, SMPL_22.parents, tuple(tuple(100 * v for v in o) for o in SMPL_22.offsets))
    (tmp_path / "cm.bvh").write_text(bvh_text(motion, centimetres))
    clip = read_clip(tmp_path / "cm.bvh")
    torch.testing.assert_close(forward_kinematics(clip.rotations, clip.root), joints, atol=1e-4, rtol=0)
    # another frame rate is resampled: 60 fps frames doubled read back as the 30 fps clip
    np.savez(tmp_path / "60.npz", rotations=np.repeat(npz.rotations.numpy(), 2, axis=0),
             root=np.repeat(npz.root.numpy(), 2, axis=0), fps=np.asarray(60))
    torch.testing.assert_close(read_clip(tmp_path / "60.npz").rotations[:-1], npz.rotations[:-1])


def test_continue_clip_places_segments_on_the_clip_and_keeps_its_frames():
    g = torch.Generator().manual_seed(0)
    segments = torch.randn(3, 8, feature_dim(22), generator=g)
    segments[1:, :4] = segments[:-1, 4:]
    clip = Clip(axis_angle_to_matrix(torch.randn(10, 22, 3, generator=g)), torch.randn(10, 3, generator=g), "random")
    features = clip_features(clip, 22, 8)
    out = continue_clip(segments, features, overlap=4)
    assert torch.equal(out[0], features) and torch.equal(out[1, :4], features[4:])
    assert torch.equal(out[1, 4:, 7:], segments[1, 4:, 7:])  # the generated rotations are untouched
    torch.testing.assert_close(out[2, 0, 4:6], out[1, 4, 4:6])  # the roots are chained


def test_clip_known_frames_blend_over_the_overlap_unless_told():
    g = torch.Generator().manual_seed(0)
    clip = Clip(axis_angle_to_matrix(0.1 * torch.randn(10, 22, 3, generator=g)), torch.randn(10, 3, generator=g), "r")
    features = clip_features(clip, 22, 8)
    normalizer = MinMaxNormalizer.fit(torch.randn(4, 8, feature_dim(22), generator=g))
    known = clip_known_frames(features, normalizer, 3, 8, 4)
    assert known.blend_frames == 4 and known.mask[0].all() and known.mask[1, :4].all()
    assert clip_known_frames(features, normalizer, 3, 8, 4, blend_frames=0).blend_frames == 0
    with pytest.raises(ValueError, match="blend_frames"):
        clip_known_frames(features, normalizer, 3, 8, 4, blend_frames=-1)


def write_one_frame(path):
    make_clip_npz(path, frames=1)


def write_refused_pickle(path):
    path.write_bytes(pickle.dumps(OrderedDict(smpl_poses=np.zeros((4, 72)))))


def write_non_smpl_bvh(path):
    path.write_text("HIERARCHY\nROOT hips\n{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation "
                    "Xrotation Yrotation\n\tEnd Site\n\t{\n\t\tOFFSET 0 1 0\n\t}\n}\nMOTION\nFrames: 2\n"
                    "Frame Time: 0.0333333\n0 0 0 0 0 0\n0 0 0 0 0 0\n")


BAD_CLIPS = {
    "missing file": ("nope.npz", None, ["clip file not found", "nope.npz"]),
    "unknown extension": ("clip.fbx", None, ["unsupported clip file", ".npz, .pkl, .bvh"]),
    "one frame": ("one.npz", write_one_frame, ["has 1 frame(s)", "at least 2"]),
    "refused pickle": ("bad.pkl", write_refused_pickle, ["refusing to load collections.OrderedDict"]),
    "not smpl": ("hips.bvh", write_non_smpl_bvh, ["not a BVH on the SMPL skeleton"]),
}


@pytest.mark.parametrize("case", list(BAD_CLIPS))
def test_a_bad_clip_fails_with_a_message_and_no_file(capsys, model_dirs, tmp_path, case):
    name, write, messages = BAD_CLIPS[case]
    clips = tmp_path / "clips"
    clips.mkdir()
    if write is not None:
        write(clips / name)
    out_dir = tmp_path / "OUT"
    out_dir.mkdir()
    code = cli.main(transition_args(model_dirs["absolute"], out_dir / "t.npz", 2, "--continue-from", clips / name))
    err = capsys.readouterr().err
    assert code != 0 and err.startswith("dpa-motion: error: ") and "Traceback" not in err
    for message in messages:
        assert message in err
    assert list(out_dir.iterdir()) == []
