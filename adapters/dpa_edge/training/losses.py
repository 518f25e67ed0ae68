"""EDGE's training objective for an x0-predicting motion model (Tseng et al. 2023, GaussianDiffusion.p_losses).

Four mean-squared terms, all on NORMALISED features as EDGE computes them (its unnormalisation before FK is
commented out): the plain reconstruction of every channel; the frame-to-frame velocity of the root and
rotation channels; joint positions by forward kinematics of the predicted and target root and rotations;
and foot skating: the predicted velocity of the contact joints on frames where the prediction itself says
the foot is in contact (contact channel > 0.95), pushed toward zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F  # noqa: N812

from dpa_edge.model.representation import CONTACT_JOINTS, NUM_CONTACTS, features_to_positions
from dpa_edge.model.skeleton import Skeleton

__all__ = ["EDGE_LOSS_CONFIG", "EdgeLossConfig", "EdgeLosses", "edge_loss"]


@dataclass(frozen=True)
class EdgeLossConfig:
    """Weights of EDGE's four loss terms and its contact threshold for the foot term (EDGE's values).

    Attributes:
        simple: weight of the MSE over all channels.
        velocity: weight of the MSE of frame differences of the root and rotation channels.
        fk: weight of the MSE of FK joint positions.
        foot: weight of the foot-skating term.
        contact_threshold: a predicted contact above this marks a static foot joint.
    """

    simple: float = 0.636
    velocity: float = 2.964
    fk: float = 0.646
    foot: float = 10.942
    contact_threshold: float = 0.95


EDGE_LOSS_CONFIG = EdgeLossConfig()


@dataclass(frozen=True)
class EdgeLosses:
    """The total loss and its weighted parts (each a scalar tensor), as EDGE logs them."""

    total: torch.Tensor
    simple: torch.Tensor
    velocity: torch.Tensor
    fk: torch.Tensor
    foot: torch.Tensor


def edge_loss(
    prediction: torch.Tensor,
    target: torch.Tensor,
    config: EdgeLossConfig = EDGE_LOSS_CONFIG,
    skeleton: Skeleton | None = None,
) -> EdgeLosses:
    """EDGE's training loss of predicted against clean normalised features.

    Args:
        prediction: (B, T, 4 + 3 + 6J) the model's x0 prediction, normalised.
        target: (B, T, 4 + 3 + 6J) the clean normalised features.
        config: the term weights and the contact threshold.
        skeleton: the FK tree; ``None`` infers SMPL_22 / SMPL_24 from J.

    Returns:
        `EdgeLosses` with ``total = simple + velocity + fk + foot`` (weights applied).
    """
    if prediction.shape != target.shape or prediction.dim() != 3 or prediction.shape[1] < 2:
        raise ValueError(
            "`prediction` and `target` must both be (batch, frames >= 2, features), got "
            f"{tuple(prediction.shape)} and {tuple(target.shape)}"
        )
    simple = F.mse_loss(prediction, target)
    motion_pred, motion_target = prediction[..., NUM_CONTACTS:], target[..., NUM_CONTACTS:]
    velocity = F.mse_loss(motion_pred[:, 1:] - motion_pred[:, :-1], motion_target[:, 1:] - motion_target[:, :-1])
    positions_pred = features_to_positions(prediction, skeleton)
    fk = F.mse_loss(positions_pred, features_to_positions(target, skeleton))
    foot = _foot_skating(positions_pred, prediction[..., :NUM_CONTACTS], config.contact_threshold)
    parts = (config.simple * simple, config.velocity * velocity, config.fk * fk, config.foot * foot)
    return EdgeLosses(sum(parts), *parts)


def _foot_skating(positions: torch.Tensor, contacts: torch.Tensor, threshold: float) -> torch.Tensor:
    """Mean square of the contact joints' frame-to-frame velocity where the predicted contact > threshold.

    The last frame has no velocity (zero), as in EDGE; the mean runs over every frame, joint and axis.
    """
    feet = positions[..., CONTACT_JOINTS, :]
    velocity = torch.zeros_like(feet)
    velocity[:, :-1] = feet[:, 1:] - feet[:, :-1]
    static = (contacts > threshold)[..., None]
    return torch.where(static, velocity, torch.zeros_like(velocity)).square().mean()
