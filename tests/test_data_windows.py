import math
from dataclasses import replace

import pytest
import torch

from dpa_edge.data import windows as w
from dpa_edge.data.embedded import embedded_clips
from dpa_edge.data.motion import MotionClip
from dpa_edge.model.rotations import axis_angle_to_matrix
from dpa_edge.model.skeleton import SMPL_22, Skeleton, forward_kinematics


def _clip(frames=40, name="c", label="everyday", seed=0, turn=0.0, wrap=False):
    """A smooth synthetic clip: walking along +x while turning `turn` radians over the clip."""
    generator = torch.Generator().manual_seed(seed)
    phase = torch.linspace(0, 2 * math.pi, frames)[:, None, None]
    amplitude = torch.rand(1, 22, 3, generator=generator) * 0.4
    vectors = amplitude * torch.sin(phase + torch.rand(1, 22, 3, generator=generator) * 6)
    vectors[:, 0] = torch.stack((torch.full((frames,), math.pi / 2), torch.zeros(frames), torch.zeros(frames)), -1)
    rotations = axis_angle_to_matrix(vectors)
    yaw = axis_angle_to_matrix(torch.tensor([0.0, 0.0, 1.0])[None] * torch.linspace(0, turn, frames)[:, None])
    rotations[:, 0] = yaw @ rotations[:, 0]
    root = torch.zeros(frames, 3)
    root[:, 0], root[:, 2] = torch.linspace(0, 1.0, frames), 0.9
    return MotionClip(name, label, 30.0, rotations, root, "test", wrap)


def test_window_starts_and_time_split():
    assert w.clip_windows(40, 30, 5) == [0, 5, 10]
    assert w.clip_windows(29, 30, 5) == []
    with pytest.raises(ValueError, match="`stride` must be a positive integer"):
        w.clip_windows(40, 30, 0)
    train, test = w.split_clip_by_time(_clip(frames=200), window=30)
    assert train.num_frames == 160 and test.num_frames == 10  # 160 train, a 30-frame gap, 10 held out
    torch.testing.assert_close(test.root_positions[0], _clip(frames=200).root_positions[190])


def test_tiling_carries_heading_and_displacement_with_a_smooth_seam():
    clip = _clip(frames=31, turn=math.pi / 2, wrap=True)
    tiled = w.tile_clip(clip, 91)
    assert tiled.num_frames == 91  # 31 + 30 + 30: each new cycle drops its first frame
    yaw = torch.atan2(tiled.local_rotations[:, 0, 1, 0], tiled.local_rotations[:, 0, 0, 0])
    turned = torch.remainder(yaw[60] - yaw[0], 2 * math.pi)
    assert float(turned) == pytest.approx(math.pi, abs=1e-4)  # two cycles of a quarter turn
    steps = torch.linalg.vector_norm(tiled.root_positions[1:] - tiled.root_positions[:-1], dim=-1)
    assert float(steps.max()) < 2.0 * float(steps[:30].max())  # no jump at the seams
    torch.testing.assert_close(tiled.root_positions[30], clip.root_positions[30])
    # Cycles move 1 m along their own heading: +x, then +y, then -x.
    torch.testing.assert_close(tiled.root_positions[-1, :2], torch.tensor([0.0, 1.0]), atol=1e-4, rtol=0)
    straight = w.tile_clip(_clip(frames=31, wrap=True), 91)
    torch.testing.assert_close(straight.root_positions[-1], torch.tensor([3.0, 0.0, 0.9]), atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match="tiling needs at least 2"):
        w.tile_clip(replace(clip, local_rotations=clip.local_rotations[:1], root_positions=clip.root_positions[:1]), 10)


def test_seam_blend_removes_a_pose_jump():
    clip = _clip(frames=31, wrap=True)
    # Make the loop imperfect: the last pose differs from the first by a large knee bend.
    rotations = clip.local_rotations.clone()
    rotations[-1, 4] = rotations[-1, 4] @ axis_angle_to_matrix(torch.tensor([0.8, 0.0, 0.0]))
    clip = replace(clip, local_rotations=rotations)
    tiled = w.tile_clip(clip, 61, blend=5)
    relative = tiled.local_rotations[30:32, 4]
    step = torch.arccos(((relative[0].T @ relative[1]).trace() - 1) / 2)
    assert float(step) < 0.3  # the 0.8 rad jump is spread over the blend


def test_merge_small_classes():
    counts = {"everyday": 5, "dance": 9, "martial": 15, "jump": 30, "acrobatic": 3}
    # acrobatic (3) -> jump (floor is absent); dance (9) -> martial; martial (24) is then large enough.
    assert w.merge_small_classes(counts, 20) == {"acrobatic": "jump", "dance": "martial"}
    # dance and martial both stay small together: the pair moves on to acrobatic, then to jump.
    merged = w.merge_small_classes({"dance": 2, "martial": 3, "acrobatic": 4, "jump": 30}, 20)
    assert merged == {"dance": "jump", "martial": "jump", "acrobatic": "jump"}
    assert "everyday" not in w.merge_small_classes(counts, 100) and w.merge_small_classes(counts, 0) == {}


def test_embedded_rules_on_the_deepmimic_clips():
    clips = [c for c in embedded_clips() if c.name.startswith("deepmimic_")]
    counts = w.embedded_window_counts(clips=clips)
    assert set(counts["train"]) == {"everyday", "dance", "martial", "acrobatic", "floor", "jump"}
    # Without tiling the dance clips give 9 training windows: dance merges into martial.
    untiled = w.embedded_window_counts(clips=clips, wrap_seconds=0)
    unmerged = w.embedded_window_counts(clips=clips, wrap_seconds=0, min_train_windows=0)
    assert unmerged["train"]["dance"] == 9 and "dance" not in untiled["train"]
    assert all(n >= 20 for label, n in untiled["train"].items() if label != "everyday")
    assert sum(untiled["train"].values()) == sum(unmerged["train"].values())
    windows = w.embedded_windows("test", clips=[c for c in clips if c.label == "dance"])
    assert windows.local_rotations.shape[1:] == (30, 22, 3, 3) and windows.root_positions.shape[1:] == (30, 3)
    assert windows.classes == ("dance",) and len(windows) == counts["test"]["dance"] > 0
    with pytest.raises(ValueError, match="`split` must be one of"):
        w.embedded_windows("validation", clips=clips)


def _symmetric_smpl() -> Skeleton:
    # Each offset averaged with its mirror image's reflection, so mirroring is exact on this skeleton.
    offsets = SMPL_22.offsets_tensor(torch.float64)
    reflect = torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)
    symmetric = 0.5 * (offsets + offsets[list(w._MIRROR)] * reflect)
    return Skeleton(SMPL_22.names, SMPL_22.parents, tuple(map(tuple, symmetric.tolist())))


def test_mirroring_reflects_positions_and_swaps_sides():
    windows = w._stack_windows([_clip(seed=3)], 30, 10, ("everyday",), {})
    mirrored = w.mirror_windows(windows)
    skeleton = _symmetric_smpl()
    original = forward_kinematics(windows.local_rotations, windows.root_positions, skeleton)
    reflected = forward_kinematics(mirrored.local_rotations, mirrored.root_positions, skeleton)
    expected = original[:, :, list(w._MIRROR)] * torch.tensor([-1.0, 1.0, 1.0])
    torch.testing.assert_close(reflected, expected, atol=1e-5, rtol=0)
    twice = w.mirror_windows(mirrored)
    torch.testing.assert_close(twice.local_rotations, windows.local_rotations)


def test_cut_windows_keeps_every_frame_in_order_and_refuses_bad_lengths():
    windows = w._stack_windows([_clip(frames=60, seed=4)], 30, 10, ("everyday",), {})
    pieces = w.cut_windows(windows, 10)
    n = len(windows)
    assert len(pieces) == 3 * n and pieces.local_rotations.shape[1] == 10
    for j in range(3):  # piece j of every window follows all pieces j - 1
        torch.testing.assert_close(pieces.local_rotations[j * n : (j + 1) * n],
                                   windows.local_rotations[:, 10 * j : 10 * (j + 1)], rtol=0, atol=0)
        torch.testing.assert_close(pieces.root_positions[j * n : (j + 1) * n],
                                   windows.root_positions[:, 10 * j : 10 * (j + 1)], rtol=0, atol=0)
    assert pieces.labels.tolist() == windows.labels.tolist() * 3 and pieces.clip_names == windows.clip_names * 3
    assert len(w.cut_windows(windows, 12)) == 2 * n  # the last 6 frames are dropped
    for bad in (0, 31):
        with pytest.raises(ValueError, match="frames"):
            w.cut_windows(windows, bad)


def test_heading_rotation_turns_about_the_first_root():
    windows = w._stack_windows([_clip(seed=4)], 30, 10, ("everyday",), {})
    turned = w.rotate_heading(windows, torch.full((len(windows),), math.pi / 2))
    before = forward_kinematics(windows.local_rotations, windows.root_positions)
    after = forward_kinematics(turned.local_rotations, turned.root_positions)
    torch.testing.assert_close(after[..., 2], before[..., 2], atol=1e-5, rtol=0)
    pivot = windows.root_positions[:, :1, None, :2]
    rel_before, rel_after = before[..., :2] - pivot, after[..., :2] - pivot
    torch.testing.assert_close(rel_after[..., 0], -rel_before[..., 1], atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="`angles` must be"):
        w.rotate_heading(windows, torch.zeros(len(windows) + 1))


def test_paper_windows_and_sequence_split_by_class():
    clips = [_clip(frames=200, name=f"{label}{i}", label=label, seed=i) for label in ("a", "b") for i in range(5)]
    train, test = w.sequence_split(clips, seed=0)
    assert len(train) == 8 and len(test) == 2 and {c.label for c in test} == {"a", "b"}
    assert not {c.name for c in train} & {c.name for c in test}
    assert [c.name for c in w.sequence_split(clips, seed=0)[1]] == [c.name for c in test]
    windows = w.dataset_windows(clips, "train")
    assert windows.local_rotations.shape == (8 * 4, 150, 22, 3, 3)  # (200 - 150) / 15 + 1 = 4 per clip
    assert windows.counts() == {"a": 16, "b": 16}


def test_feature_windows():
    windows = w._stack_windows([_clip(seed=5)], 30, 10, ("everyday",), {})
    features = w.feature_windows(windows)
    assert features.shape == (len(windows), 30, 4 + 3 + 6 * 22)
