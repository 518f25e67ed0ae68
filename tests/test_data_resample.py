import math

import pytest
import torch

from dpa_edge.data.motion import SourceMotion
from dpa_edge.data.resample import frame_times_from_rate, resample, resample_motion
from dpa_edge.model.rotations import axis_angle_to_matrix
from dpa_edge.model.skeleton import Skeleton


def _z_rotations(angles):
    vectors = torch.zeros(len(angles), 1, 3, dtype=torch.float64)
    vectors[:, 0, 2] = torch.tensor(angles, dtype=torch.float64)
    return axis_angle_to_matrix(vectors)


def test_exact_divisor_keeps_source_frames():
    generator = torch.Generator().manual_seed(0)
    rotations = axis_angle_to_matrix(torch.randn(12, 3, 3, generator=generator, dtype=torch.float64) * 0.5)
    positions = torch.randn(12, 3, generator=generator, dtype=torch.float64)
    new_rotations, new_positions = resample(frame_times_from_rate(12, 60), rotations, positions, fps=30)
    assert new_rotations.shape == (6, 3, 3, 3)
    torch.testing.assert_close(new_rotations, rotations[::2])
    torch.testing.assert_close(new_positions, positions[::2])


def test_slerp_and_lerp_follow_each_frames_own_time():
    # Mixed durations: 0.1 s then 0.2 s; at 10 fps the output frames sit at 0, 0.1, 0.2, 0.3 s.
    times = torch.tensor([0.0, 0.1, 0.3], dtype=torch.float64)
    rotations = _z_rotations([0.0, 0.0, math.pi / 2])
    positions = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [3.0, 0.0, 0.0]], dtype=torch.float64)
    new_rotations, new_positions = resample(times, rotations, positions, fps=10)
    assert new_rotations.shape[0] == 4
    torch.testing.assert_close(new_positions[:, 0], torch.tensor([0.0, 1.0, 2.0, 3.0], dtype=torch.float64))
    torch.testing.assert_close(new_rotations[2, 0], _z_rotations([math.pi / 4])[0, 0])


def test_rounded_durations_keep_the_last_frame():
    # DeepMimic's walk stores 0.033332 s per frame for 30 fps: 39 frames must stay 39.
    times = torch.arange(39, dtype=torch.float64) * 0.033332
    rotations = torch.eye(3, dtype=torch.float64).repeat(39, 1, 1, 1)
    new_rotations, _ = resample(times, rotations, torch.zeros(39, 3, dtype=torch.float64), fps=30)
    assert new_rotations.shape[0] == 39


@pytest.mark.parametrize("fps", [0, -30, float("nan"), float("inf"), True, "30"])
def test_rates_that_cannot_be_resampled_are_refused(fps):
    rotations = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1, 1)
    with pytest.raises(ValueError, match="positive finite frame rate"):
        resample(torch.tensor([0.0, 0.1, 0.2], dtype=torch.float64), rotations, torch.zeros(3, 3), fps=fps)
    with pytest.raises(ValueError, match="positive finite frame rate"):
        frame_times_from_rate(3, fps)


def test_bad_frame_times_are_refused():
    rotations = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1, 1)
    positions = torch.zeros(3, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="increase strictly"):
        resample(torch.tensor([0.0, 0.1, 0.1], dtype=torch.float64), rotations, positions)
    with pytest.raises(ValueError, match="share a non-zero first dimension"):
        resample(torch.tensor([0.0, 0.1], dtype=torch.float64), rotations, positions)


def test_resample_motion_keeps_the_skeleton():
    skeleton = Skeleton(("root",), (-1,), ((0.0, 0.0, 0.0),))
    motion = SourceMotion(
        skeleton, _z_rotations([0.0, 1.0, 2.0]), torch.zeros(3, 3, dtype=torch.float64),
        torch.tensor([0.0, 0.0625, 0.125], dtype=torch.float64),
    )  # fmt: skip
    resampled = resample_motion(motion, fps=16)
    assert resampled.skeleton == skeleton and resampled.num_frames == 3
    resampled = resample_motion(motion, fps=32)
    assert resampled.num_frames == 5
    torch.testing.assert_close(resampled.frame_times[-1], torch.tensor(0.125, dtype=torch.float64))
