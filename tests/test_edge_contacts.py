"""The foot-contact projection: planted feet held still, every other frame pair untouched, overlaps identical."""
import dataclasses

import pytest
import torch

from dpa_edge.data import embedded_clips
from dpa_edge.generation.contacts import foot_contact_projection, hold_planted_feet, planted_slide
from dpa_edge.model.pretrained import DEFAULT_MODEL_DIR
from dpa_edge.model.representation import HORIZONTAL_ROOT_CHANNELS, MinMaxNormalizer, motion_to_features


def _features(root_velocity: bool, frames: int = 60):
    """A real clip, skating: its root drifts 2 cm a frame, so a planted foot slides."""
    clip = max(embedded_clips(), key=lambda c: c.local_rotations.shape[0])
    rotations, root = clip.local_rotations[:frames].float(), clip.root_positions[:frames].float().clone()
    root[:, 0] += 0.02 * torch.arange(frames)
    features = motion_to_features(rotations, root)[None]
    normalizer = MinMaxNormalizer.from_pretrained(DEFAULT_MODEL_DIR)  # the shipped model's ranges (root velocity)
    if not root_velocity:  # absolute horizontal roots within +-10 m
        rc = list(HORIZONTAL_ROOT_CHANNELS)
        scale, offset = normalizer.scale.clone(), normalizer.offset.clone()
        scale[rc], offset[rc] = 0.1, 0.0
        normalizer = dataclasses.replace(normalizer, scale=scale, offset=offset, root_velocity=False)
    return normalizer.normalize(features), normalizer


def _with_contacts(x, normalizer, planted):
    """x with contact channels set: ``planted`` (T, 4) bool -> 1 (planted) or 0 in data units."""
    out = x.clone()
    value = torch.where(planted, 1.0, 0.0)
    out[..., :4] = value * normalizer.scale[:4] + normalizer.offset[:4]
    return out


@pytest.mark.parametrize("root_velocity", [True, False])
def test_a_planted_foot_is_held_still_and_unplanted_pairs_are_untouched(root_velocity):
    x, normalizer = _features(root_velocity)
    T = x.shape[1]
    planted = torch.zeros(T, 4, dtype=torch.bool)
    planted[10:20, 0] = True  # the left ankle planted over frames 10..19: pairs (10, 11) .. (18, 19)
    x = _with_contacts(x, normalizer, planted)
    slide, any_planted = planted_slide(x, normalizer)
    assert any_planted[0].nonzero().flatten().tolist() == list(range(10, 19))
    held = hold_planted_feet(x, normalizer)
    after, _ = planted_slide(_with_contacts(held, normalizer, planted), normalizer)
    assert after[0, 10:19].abs().max() < 1e-5  # the ankle no longer slides
    assert slide[0, 10:19].abs().max() > 1e-3  # it did before
    other = [c for c in range(x.shape[-1]) if c not in HORIZONTAL_ROOT_CHANNELS]
    assert torch.equal(held[..., other], x[..., other])  # rotations, height, contacts untouched
    rc = list(HORIZONTAL_ROOT_CHANNELS)
    if root_velocity:  # steps outside the planted pairs bit-identical
        untouched = [t for t in range(T) if not 10 <= t < 19]
        assert torch.equal(held[0][untouched][:, rc], x[0][untouched][:, rc])
    else:  # frames before the first planted pair identical, later ones translated
        assert torch.equal(held[0, :11, rc], x[0, :11, rc])


def test_without_predicted_contact_nothing_changes():
    x, normalizer = _features(True)
    x = _with_contacts(x, normalizer, torch.zeros(x.shape[1], 4, dtype=torch.bool))
    assert torch.equal(hold_planted_feet(x, normalizer), x)


def test_the_projection_keeps_segment_overlaps_identical():
    x, normalizer = _features(True, frames=50)
    planted = torch.zeros(50, 4, dtype=torch.bool)
    planted[5:40, 1] = True
    x = _with_contacts(x, normalizer, planted)
    L, o = 20, 10
    segments = torch.stack([x[0, k * (L - o): k * (L - o) + L] for k in range(4)])[None]  # (1, 4, 20, C)
    projected = foot_contact_projection(normalizer, overlap=o)(segments)
    assert projected.shape == segments.shape
    for k in range(3):
        assert torch.equal(projected[0, k, L - o:], projected[0, k + 1, :o])
    assert not torch.equal(projected, segments)
