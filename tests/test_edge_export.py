"""Motion files and assembly: npz / pkl / bvh / gif / mp4 from a tiny model's transition, BVH round trip."""

import json
import pickle
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from dpa_edge import DanceDecoder, MinMaxNormalizer, save_model_with_normalizer
from dpa_edge.cli import generate_transition, load_motion_model, write_transition
from dpa_edge.io.export import (
    atomic_output,
    check_extension,
    matrix_to_euler,
    mp4_available,
    pad_to_smpl_24,
    z_up_to_y_up_matrix,
)
from dpa_edge.model.assembly import assemble_motion, crossfade_rotations
from dpa_edge.model.representation import feature_dim
from dpa_edge.model.rotations import axis_angle_to_matrix, rotation_6d_to_matrix
from dpa_edge.model.skeleton import SMPL_22, SMPL_24, forward_kinematics
from dpa_edge.training.train import TrainConfig

CLASSES = ["everyday", "dance", "martial"]


def make_tiny_model_dir(directory: Path, seq_len: int = 12) -> Path:
    """A tiny class-conditioned DanceDecoder (22 joints) in the `dpa_edge.model.pretrained` directory layout."""
    torch.manual_seed(0)
    nfeats = feature_dim(22)
    model = DanceDecoder(nfeats=nfeats, seq_len=seq_len, latent_dim=16, ff_size=32, num_layers=1, num_heads=2,
                         dropout=0.0, cond_feature_dim=None, num_classes=len(CLASSES))
    normalizer = MinMaxNormalizer.fit(torch.randn(32, nfeats))
    save_model_with_normalizer(model.eval(), normalizer, directory)
    (directory / "classes.json").write_text(json.dumps(CLASSES))
    (directory / "training.json").write_text(json.dumps({"config": TrainConfig(window=seq_len).to_dict()}))
    return directory


@pytest.fixture(scope="module")
def transition(tmp_path_factory):
    motion_model = load_motion_model(make_tiny_model_dir(tmp_path_factory.mktemp("tiny")))
    return generate_transition(motion_model, "everyday", "dance", "mdpa", num_segments=3, num_inference_steps=3,
                               seed=0, progress=False)


# ------------------------------------------------------------------------------------------ a BVH reader


def _rotation(axis: str, degrees: np.ndarray) -> np.ndarray:
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    i, j = {"X": (1, 2), "Y": (2, 0), "Z": (0, 1)}[axis]
    matrix = np.zeros(degrees.shape + (3, 3))
    matrix[..., "XYZ".index(axis), "XYZ".index(axis)] = 1.0
    matrix[..., i, i], matrix[..., i, j], matrix[..., j, i], matrix[..., j, j] = c, -s, s, c
    return matrix


def read_bvh_positions(text: str) -> tuple[list[str], np.ndarray, float]:
    """Parse a BVH and return joint names, world positions (T, J, 3) by standard BVH FK, and the frame time."""
    hierarchy, motion = text.split("MOTION")
    names, parents, offsets, channels, stack = [], [], [], [], []
    tokens = iter(hierarchy.split())
    for token in tokens:
        if token in ("ROOT", "JOINT"):
            names.append(next(tokens))
            parents.append(stack[-1] if stack else -1)
            stack.append(len(names) - 1)
        elif token == "End":
            stack.append(None)
        elif token == "OFFSET":
            offset = [float(next(tokens)) for _ in range(3)]
            if stack[-1] is not None:
                offsets.append(offset)
        elif token == "CHANNELS":
            channels.append([next(tokens) for _ in range(int(next(tokens)))])
        elif token == "}":
            stack.pop()
    lines = motion.strip().splitlines()
    frame_time = float(lines[1].split(":")[1])
    values = np.array([[float(v) for v in line.split()] for line in lines[2:]])
    positions, rotations, column = [], [], 0
    for joint, joint_channels in enumerate(channels):
        data = values[:, column : column + len(joint_channels)]
        column += len(joint_channels)
        local = np.broadcast_to(np.eye(3), (len(values), 3, 3))
        translation = np.zeros((len(values), 3))
        for k, name in enumerate(joint_channels):
            if name.endswith("position"):
                translation[:, "XYZ".index(name[0])] = data[:, k]
            else:
                local = local @ _rotation(name[0], data[:, k])
        offset = np.asarray(offsets[joint])
        if parents[joint] < 0:
            positions.append(translation + offset)
            rotations.append(local)
        else:
            parent_rotation = rotations[parents[joint]]
            positions.append(positions[parents[joint]] + parent_rotation @ offset)
            rotations.append(parent_rotation @ local)
    return names, np.stack(positions, axis=1), frame_time


# ---------------------------------------------------------------------------------------------- files


def test_npz_holds_motion_records_and_settings(transition, tmp_path):
    path = write_transition(tmp_path / "t.npz", transition, progress=False)
    data = np.load(path)
    frames = transition.motion.num_frames
    assert frames == 12 + 2 * 6
    assert data["features"].shape == (frames, feature_dim(22))
    assert data["rotations"].shape == (frames, 22, 3, 3)
    assert data["root"].shape == (frames, 3) and data["joints"].shape == (frames, 22, 3)
    assert int(data["fps"]) == 30 and int(data["seed"]) == 0
    assert data["weights"].shape == (3, 3) and data["energy"].shape == (3,)
    assert data["objective"].shape == (3,) and data["overlap_cost"].shape == (3,)
    assert str(data["method"]) == "mdpa" and str(data["source"]) == "everyday" and str(data["target"]) == "dance"
    assert list(data["class_names"]) == CLASSES
    np.testing.assert_allclose(data["weights"][:, 0], 0.0)
    np.testing.assert_allclose(data["weights"][:, -1], 1.0)


def test_pkl_has_edge_layout(transition, tmp_path):
    path = write_transition(tmp_path / "t.pkl", transition, progress=False)
    with open(path, "rb") as handle:
        data = pickle.load(handle)
    frames = transition.motion.num_frames
    assert set(data) == {"smpl_poses", "smpl_trans", "full_pose"}
    assert all(type(value) is np.ndarray for value in data.values())
    assert data["smpl_poses"].shape == (frames, 72)
    assert data["smpl_trans"].shape == (frames, 3) and data["full_pose"].shape == (frames, 24, 3)
    np.testing.assert_allclose(data["smpl_poses"][:, 66:], 0.0, atol=1e-6)  # identity hands
    rotations = axis_angle_to_matrix(torch.from_numpy(data["smpl_poses"]).reshape(frames, 24, 3))
    fk = forward_kinematics(rotations, torch.from_numpy(data["smpl_trans"]), SMPL_24)
    np.testing.assert_allclose(fk.numpy(), data["full_pose"], atol=1e-4)
    np.testing.assert_allclose(data["full_pose"][:, :22], transition.motion.joints.numpy(), atol=1e-4)


def test_bvh_round_trip_gives_the_joint_positions_y_up(transition, tmp_path):
    path = write_transition(tmp_path / "t.bvh", transition, progress=False)
    names, positions, frame_time = read_bvh_positions(path.read_text())
    assert sorted(names) == sorted(SMPL_22.names)
    assert frame_time == pytest.approx(1 / 30)
    expected = transition.motion.joints.double() @ z_up_to_y_up_matrix().T
    order = [SMPL_22.names.index(name) for name in names]
    np.testing.assert_allclose(positions, expected[:, order].numpy(), atol=1e-4)


def test_gif_and_mp4_open_with_frames(transition, tmp_path):
    gif = write_transition(tmp_path / "t.gif", transition, progress=False)
    frames = iio.imread(gif)
    assert frames.ndim == 4 and frames.shape[0] > 1 and frames.shape[-1] in (3, 4)
    assert frames[0].std() > 0  # something is drawn
    if mp4_available():
        mp4 = write_transition(tmp_path / "t.mp4", transition, progress=False)
        assert mp4.stat().st_size > 0


def test_unknown_extension_lists_the_supported_ones():
    with pytest.raises(ValueError, match=r"\.npz, \.pkl, \.bvh, \.gif, \.mp4"):
        check_extension("motion.fbx")


def test_atomic_output_leaves_nothing_on_failure(tmp_path):
    with pytest.raises(RuntimeError), atomic_output(tmp_path / "x.npz") as temporary:
        temporary.write_bytes(b"partial")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_atomic_output_gets_the_permissions_of_a_plain_file(tmp_path):
    with atomic_output(tmp_path / "x.npz") as temporary:
        temporary.write_bytes(b"done")
    (tmp_path / "plain").write_bytes(b"done")
    assert (tmp_path / "x.npz").stat().st_mode == (tmp_path / "plain").stat().st_mode


# ------------------------------------------------------------------------------------------ conversions


def _zxy(a, b, c):
    """Rz(a) @ Rx(b) @ Ry(c) for angle arrays in radians."""
    return _rotation("Z", np.degrees(a)) @ _rotation("X", np.degrees(b)) @ _rotation("Y", np.degrees(c))


def test_euler_decomposition_reconstructs_rotations_including_gimbal_lock():
    g = torch.Generator().manual_seed(0)
    random = axis_angle_to_matrix(torch.randn(200, 3, generator=g, dtype=torch.float64) * 2).numpy()
    locked = _zxy(np.array([0.7, -2.0]), np.array([np.pi / 2, -np.pi / 2]), np.array([0.2, 1.0]))
    matrices = torch.from_numpy(np.concatenate((random, locked)))
    a, b, c = matrix_to_euler(matrices).numpy().T
    np.testing.assert_allclose(_zxy(a, b, c), matrices.numpy(), atol=1e-7)


def test_pad_to_smpl_24_adds_identity_hands():
    rotations = axis_angle_to_matrix(torch.randn(5, 22, 3))
    padded = pad_to_smpl_24(rotations)
    assert padded.shape == (5, 24, 3, 3)
    torch.testing.assert_close(padded[:, 22:], torch.eye(3).expand(5, 2, 3, 3))
    with pytest.raises(ValueError, match="22"):
        pad_to_smpl_24(rotations[:, :10])


# ------------------------------------------------------------------------------------------ assembly


def test_rotation_crossfade_keeps_segments_and_slerps_overlaps():
    g = torch.Generator().manual_seed(1)
    rotations = rotation_6d_to_matrix(torch.randn(3, 8, 22, 6, generator=g, dtype=torch.float64))
    out = crossfade_rotations(rotations, overlap=4)
    assert out.shape == (8 + 2 * 4, 22, 3, 3)
    eye = torch.eye(3, dtype=torch.float64).expand_as(out)
    torch.testing.assert_close(out @ out.transpose(-1, -2), eye)  # still rotations
    torch.testing.assert_close(out[:4], rotations[0, :4])  # frames of one segment only
    torch.testing.assert_close(out[12:], rotations[2, 4:])
    # an overlap frame lies on the geodesic between the two segments' frames, at the fade weight i+1 / o+1
    fade = torch.arange(1, 5, dtype=torch.float64)[:, None] / 5
    total = _angle(rotations[0, 4:], rotations[1, :4])
    torch.testing.assert_close(_angle(rotations[0, 4:], out[4:8]), fade * total)
    torch.testing.assert_close(_angle(out[4:8], rotations[1, :4]), (1 - fade) * total)


def _angle(a, b):
    cos = (((a.transpose(-1, -2) @ b).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    return torch.arccos(cos)


def test_assemble_motion_leaves_stitched_overlaps_unchanged():
    g = torch.Generator().manual_seed(2)
    segments = torch.randn(3, 8, feature_dim(22), generator=g, dtype=torch.float64)
    segments[1:, :4] = segments[:-1, 4:]  # hard stitching
    motion = assemble_motion(segments, overlap=4)
    assert motion.features.shape == (16, feature_dim(22))
    torch.testing.assert_close(motion.features[:8, :7], segments[0, :, :7])
    torch.testing.assert_close(motion.rotations[4:12], rotation_6d_to_matrix(segments[1, :, 7:].unflatten(-1, (22, 6))))
    torch.testing.assert_close(motion.joints, forward_kinematics(motion.rotations, motion.root))



def test_frame_segments_follow_the_stitching(transition):
    # L = 12, o = 6: under copy frames 0-11 carry segment 0's mix, 12-17 segment 1's, 18-23 segment 2's
    import dataclasses

    segments = transition.frame_segments()
    np.testing.assert_array_equal(segments, [0] * 12 + [1] * 6 + [2] * 6)
    weights = transition.result.weights[-1, 0].numpy()
    copied = dataclasses.replace(transition, stitching="copy")
    np.testing.assert_allclose(copied.frame_weights(), weights[segments], rtol=1e-6)
    # the default crossfade: each overlap blends the two segments' weights with the raised cosine
    assert transition.stitching == "crossfade"
    ramp = (1 - np.cos(np.pi * np.arange(1, 7) / 7)) / 2
    expected = np.concatenate([np.full(6, weights[0]), (1 - ramp) * weights[0] + ramp * weights[1],
                               (1 - ramp) * weights[1] + ramp * weights[2], np.full(6, weights[2])])
    np.testing.assert_allclose(transition.frame_weights(), expected, rtol=1e-5, atol=1e-6)


# ------------------------------------------------------------------------------------------ rendering


def test_side_by_side_frames_have_video_friendly_sizes_and_move(transition):
    from dpa_edge.io.render import Panel, render_frames

    joints = transition.motion.joints.numpy()
    panels = [Panel("A", joints, transition.frame_weights()), Panel("B", joints[::-1].copy())]
    frames, fps = render_frames(panels, render_fps=15, progress=False)
    assert fps == 15 and len(frames) == -(-len(joints) // 2)
    height, width, _ = frames[0].shape
    assert height % 16 == 0 and width == 2 * height  # H.264 wants multiples of 16
    assert any(not np.array_equal(frames[0], frame) for frame in frames[1:])
    with pytest.raises(ValueError, match="same T"):
        render_frames([panels[0], Panel("C", joints[:5])], progress=False)


def test_assemble_motion_chains_segments_that_each_start_at_the_origin():
    # A root-velocity model decodes every segment from the origin; assembly places them end to end.
    K, L, o = 3, 8, 4
    path = torch.zeros(L + (K - 1) * (L - o), 139)
    path[:, 4] = torch.arange(path.shape[0], dtype=torch.float32) * 0.1  # walking along x
    path[:, 7:] = torch.tensor([1.0, 0, 0, 0, 1, 0]).repeat(22)  # identity rotations
    segments = torch.stack([path[k * (L - o): k * (L - o) + L] for k in range(K)])
    segments[..., 4:6] -= segments[:, :1, 4:6].clone()
    motion = assemble_motion(segments, overlap=o)
    torch.testing.assert_close(motion.root[:, 0], path[:, 4])
