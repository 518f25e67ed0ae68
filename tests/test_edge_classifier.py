"""Tests for dpa_edge.evaluation.classifier: canonical frame, a separable toy problem, save/load, sliding windows."""

import math

import pytest
import torch

from dpa_edge.data.windows import WindowSet
from dpa_edge.evaluation.classifier import (
    MotionClassifier,
    accuracy,
    canonical_positions,
    motion_positions,
    train_classifier,
    window_positions,
)
from dpa_edge.evaluation.curves import sequence_probabilities, target_probability
from dpa_edge.model.representation import motion_to_features
from dpa_edge.model.rotations import axis_angle_to_matrix

FRAMES, JOINTS = 12, 22


pytestmark = pytest.mark.usefixtures("one_thread")


def toy_windows(per_class: int = 24, seed: int = 0) -> WindowSet:
    """Class 0 stands still; class 1 walks along its heading and swings its left knee. Random headings."""
    generator = torch.Generator().manual_seed(seed)
    labels = torch.arange(2).repeat_interleave(per_class)
    n = len(labels)
    heading = torch.rand(n, generator=generator) * 2 * math.pi
    angles = torch.zeros(n, FRAMES, JOINTS, 3)
    angles[:, :, 0, 2] = heading[:, None]
    swing = torch.sin(torch.linspace(0, 2 * math.pi, FRAMES))
    angles[labels == 1, :, 4, 0] = 0.8 * swing
    rotations = axis_angle_to_matrix(angles)
    speed = labels.float()[:, None] * 0.05 * torch.arange(FRAMES)
    direction = torch.stack([torch.cos(heading), torch.sin(heading)], dim=-1)
    roots = torch.zeros(n, FRAMES, 3)
    roots[..., :2] = speed[..., None] * direction[:, None] + torch.randn(n, 1, 2, generator=generator)
    roots[..., 2] = 0.9
    return WindowSet(rotations, roots, labels, ("still", "walk"), tuple(f"clip{i}" for i in range(n)))


@pytest.fixture(scope="module")
def trained():
    torch.manual_seed(0)
    return train_classifier(toy_windows(), epochs=15, batch_size=16, hidden=8, lr=1e-2, seed=0)


def test_canonical_frame_removes_heading_and_horizontal_offset():
    windows = toy_windows(per_class=3)
    positions = window_positions(windows)
    canonical = canonical_positions(positions)
    assert torch.allclose(canonical[:, 0, 0, :2], torch.zeros(6, 2), atol=1e-5)
    assert torch.allclose(canonical[:, 0, 0, 2], positions[:, 0, 0, 2], atol=1e-5)
    across = canonical[:, 0, 1] - canonical[:, 0, 2]
    assert torch.allclose(across[:, 1], torch.zeros(6), atol=1e-5) and (across[:, 0] > 0).all()
    # same class, different heading -> the same canonical window
    assert torch.allclose(canonical[0], canonical[1], atol=1e-4)


def test_learns_a_separable_toy_problem(trained):
    held_out = toy_windows(per_class=10, seed=1)
    scores = accuracy(trained, held_out)
    assert scores["accuracy"] == 1.0 and scores["balanced_accuracy"] == 1.0
    assert scores["count"] == {"still": 10, "walk": 10}
    probabilities = trained.predict_proba(window_positions(held_out))
    assert probabilities.shape == (20, 2)
    assert torch.allclose(probabilities.sum(dim=-1), torch.ones(20))


def test_features_and_positions_give_the_same_probabilities(trained):
    windows = toy_windows(per_class=2, seed=2)
    features = motion_to_features(windows.local_rotations, windows.root_positions)
    from_features = trained.predict_proba(features)
    from_positions = trained.predict_proba(window_positions(windows))
    assert torch.allclose(from_features, from_positions, atol=1e-4)
    assert motion_positions(features).shape == (4, FRAMES, JOINTS, 3)


def test_save_load_round_trip(trained, tmp_path):
    trained.save_pretrained(tmp_path)
    assert (tmp_path / "config.json").is_file()
    assert any(path.suffix == ".safetensors" for path in tmp_path.iterdir())
    loaded = MotionClassifier.from_pretrained(tmp_path).eval()
    assert loaded.classes == ("still", "walk")
    positions = window_positions(toy_windows(per_class=2, seed=3))
    assert torch.equal(loaded.predict_proba(positions), trained.predict_proba(positions))


def test_sliding_windows_along_a_sequence(trained):
    windows = toy_windows(per_class=1, seed=4)
    still, walk = window_positions(windows)
    sequence = torch.cat([still, walk + (still[-1, 0] - walk[0, 0])])[None]  # still, then walking
    curve, centres = target_probability(trained, sequence, "walk", window=FRAMES, stride=2)
    assert curve.shape == (1, FRAMES // 2 + 1) and centres[0] == (FRAMES - 1) / 2
    assert curve[0, 0] < 0.5 < curve[0, -1]
    probabilities, _ = sequence_probabilities(trained, sequence, window=FRAMES, stride=FRAMES)
    assert probabilities.shape == (1, 2, 2)


def test_errors_name_the_argument(trained):
    with pytest.raises(ValueError, match="unknown class 'dance'.*'still', 'walk'"):
        trained.class_index("dance")
    with pytest.raises(ValueError, match="at least 2 classes"):
        MotionClassifier(classes=("one",))
    with pytest.raises(ValueError, match="`epochs`"):
        train_classifier(toy_windows(per_class=1), epochs=0)
    with pytest.raises(ValueError, match="`window`"):
        sequence_probabilities(trained, torch.zeros(1, 4, JOINTS, 3), window=8)
