import dataclasses

import pytest
import torch

from dpa_edge.model.representation import features_to_positions
from dpa_edge.training.losses import EDGE_LOSS_CONFIG, EdgeLossConfig, edge_loss


def _features(batch=2, frames=6, joints=22, seed=0):
    generator = torch.Generator().manual_seed(seed)
    return torch.rand(batch, frames, 7 + 6 * joints, generator=generator, dtype=torch.float64) * 2 - 1


def test_edge_weights():
    assert (EDGE_LOSS_CONFIG.simple, EDGE_LOSS_CONFIG.velocity, EDGE_LOSS_CONFIG.fk, EDGE_LOSS_CONFIG.foot) == (
        0.636,
        2.964,
        0.646,
        10.942,
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        EDGE_LOSS_CONFIG.foot = 1.0


def test_perfect_prediction_of_static_feet_costs_nothing():
    target = _features()
    target[..., :4] = 0.0  # no predicted contact
    losses = edge_loss(target, target)
    for part in (losses.total, losses.simple, losses.velocity, losses.fk, losses.foot):
        assert part == 0


def test_parts_match_their_definitions():
    prediction, target = _features(seed=1), _features(seed=2)
    losses = edge_loss(prediction, target)
    torch.testing.assert_close(losses.simple, 0.636 * (prediction - target).square().mean())
    dp, dt = prediction[:, 1:, 4:] - prediction[:, :-1, 4:], target[:, 1:, 4:] - target[:, :-1, 4:]
    torch.testing.assert_close(losses.velocity, 2.964 * (dp - dt).square().mean())
    fk = (features_to_positions(prediction) - features_to_positions(target)).square().mean()
    torch.testing.assert_close(losses.fk, 0.646 * fk)
    torch.testing.assert_close(losses.total, losses.simple + losses.velocity + losses.fk + losses.foot)


def test_velocity_ignores_contacts_and_constant_offsets():
    target = _features()
    shifted = target.clone()
    shifted[..., 20] += 0.3  # the same offset on every frame of a rotation channel
    shifted[..., 1] = 1.0 - shifted[..., 1]  # contacts change from frame to frame
    assert edge_loss(shifted, target).velocity < 1e-20
    assert edge_loss(shifted, target).simple > 0


def test_foot_term_only_where_prediction_says_contact():
    target = _features(batch=1, frames=4)
    moving = target.clone()
    moving[..., 4] += torch.arange(4, dtype=torch.float64) * 0.1  # the root (and every foot) slides along x
    moving[..., :4] = 0.0
    assert edge_loss(moving, target).foot == 0
    moving[:, 1, 0] = 0.96  # the left ankle claims contact on frame 1 only
    feet = features_to_positions(moving)[0, :, [7, 8, 10, 11]]
    slide = feet[2, 0] - feet[1, 0]  # frame 1's forward velocity of the left ankle
    expected = 10.942 * slide.square().sum() / (4 * 4 * 3)
    torch.testing.assert_close(edge_loss(moving, target).foot, expected)
    moving[:, 3, :] = 1.0  # contact on the last frame adds nothing: it has no velocity
    torch.testing.assert_close(edge_loss(moving, target).foot, expected)


def test_custom_weights_and_gradients():
    prediction = _features(seed=3).requires_grad_()
    target = _features(seed=4)
    only_fk = EdgeLossConfig(simple=0.0, velocity=0.0, fk=1.0, foot=0.0)
    losses = edge_loss(prediction, target, only_fk)
    torch.testing.assert_close(losses.total, losses.fk)
    losses.total.backward()
    assert prediction.grad[..., :4].abs().max() == 0 and prediction.grad[..., 4:].abs().max() > 0


def test_bad_shapes():
    with pytest.raises(ValueError, match="frames >= 2"):
        edge_loss(_features(frames=1), _features(frames=1))
    with pytest.raises(ValueError, match="must both be"):
        edge_loss(_features(), _features(joints=24))
