"""Foot-contact projection: feet whose contact the model predicts are held still in the world.

A kinematic stand-in for PhysDiff's physics projection (Yuan et al. 2023), without a simulator: on the x0 estimate
of the whole sequence, every frame pair (t, t + 1) in which the model's own contact channels say a foot joint
(ankles, toes) is planted at both frames gets its root moved so that the joint does not slide horizontally (the
mean slide of the planted joints is taken out of the root's step). The joint rotations, the height and every
frame pair without a planted foot are left as they are; the sequence is cut back into its overlapping segments,
so the overlaps stay identical. It runs as the sampler's ``denoised_fn`` (after the rotation projection).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from dpa_edge.model.representation import (
    CONTACT_JOINTS,
    HORIZONTAL_ROOT_CHANNELS,
    NUM_CONTACTS,
    ROOT_CHANNELS,
    MinMaxNormalizer,
)
from dpa_edge.model.rotations import rotation_6d_to_matrix
from dpa_edge.model.skeleton import Skeleton, forward_kinematics

CONTACT_PROBABILITY = 0.5
"""A foot joint is planted where its contact channel, unnormalised, exceeds this."""

_ROTATION_START = NUM_CONTACTS + len(ROOT_CHANNELS)


def planted_slide(features: torch.Tensor, normalizer: MinMaxNormalizer, skeleton: Skeleton | None = None,
                  threshold: float = CONTACT_PROBABILITY) -> tuple[torch.Tensor, torch.Tensor]:
    """The mean horizontal slide of the planted foot joints per frame pair, (..., T - 1, 2), and where any is.

    ``features`` (..., T, C) are in the model's (normalised) space; a joint is planted for the pair (t, t + 1)
    where its unnormalised contact exceeds ``threshold`` at both frames. The slide is the joint's world
    displacement, the root's step included.
    """
    contacts = _unnormalised(features, normalizer, slice(0, NUM_CONTACTS)) > threshold
    planted = contacts[..., :-1, :] & contacts[..., 1:, :]  # (..., T - 1, 4)
    rotations = _unnormalised(features, normalizer, slice(_ROTATION_START, None)).unflatten(-1, (-1, 6))
    local = forward_kinematics(rotation_6d_to_matrix(rotations), torch.zeros_like(features[..., :3]), skeleton)
    feet = local[..., list(CONTACT_JOINTS), :2]  # (..., T, 4, 2): the joints' places relative to the root
    slide = feet[..., 1:, :, :] - feet[..., :-1, :, :] + _root_steps(features, normalizer)[..., None, :]
    weight = planted.to(slide.dtype)
    count = weight.sum(-1, keepdim=True)
    mean = (slide * weight[..., None]).sum(-2) / count.clamp(min=1)
    return mean, count[..., 0] > 0


def hold_planted_feet(features: torch.Tensor, normalizer: MinMaxNormalizer, skeleton: Skeleton | None = None,
                      threshold: float = CONTACT_PROBABILITY) -> torch.Tensor:
    """``features`` (..., T, C) in the model's space with the planted feet's slide taken out of the root's steps.

    Only the horizontal root channels change: at the planted pairs' steps with a root-velocity normaliser, from
    the first planted pair on with absolute roots (a translation of what follows).
    """
    slide, any_planted = planted_slide(features, normalizer, skeleton, threshold)
    correction = torch.where(any_planted[..., None], slide, torch.zeros_like(slide))  # metres per pair
    rc = list(HORIZONTAL_ROOT_CHANNELS)
    scale = normalizer.scale[rc].to(features)
    out = features.clone()
    if normalizer.root_velocity:  # channel t holds the step p[t+1] - p[t]
        out[..., :-1, rc] = torch.where(any_planted[..., None], features[..., :-1, rc] - correction * scale,
                                        features[..., :-1, rc])
    else:
        out[..., 1:, rc] = features[..., 1:, rc] - correction.cumsum(-2) * scale
    return out


def foot_contact_projection(normalizer: MinMaxNormalizer, overlap: int, skeleton: Skeleton | None = None,
                            threshold: float = CONTACT_PROBABILITY) -> Callable[[torch.Tensor], torch.Tensor]:
    """A ``denoised_fn`` for (B, K, L, C) segments sharing ``overlap`` frames.

    :func:`hold_planted_feet` on their sequence, cut back into the segments (the overlaps identical). The
    scheduler's own clipping of x0 (EDGE's) applies afterwards as to any estimate.
    """

    def project(x: torch.Tensor) -> torch.Tensor:
        B, K, L = x.shape[:3]
        stride = L - overlap
        sequence = torch.cat([x[:, 0]] + [x[:, k, overlap:] for k in range(1, K)], dim=1)
        held = hold_planted_feet(sequence, normalizer, skeleton, threshold)
        return torch.stack([held[:, k * stride: k * stride + L] for k in range(K)], dim=1)

    return project


def _unnormalised(features: torch.Tensor, normalizer: MinMaxNormalizer, channels: slice) -> torch.Tensor:
    """Channels of model-space features in data units, clipped to the range first (as `unnormalize` does)."""
    lo, hi = normalizer.feature_range
    scale, offset = normalizer.scale[channels].to(features), normalizer.offset[channels].to(features)
    return (features[..., channels].clamp(lo, hi) - offset) / scale


def _root_steps(features: torch.Tensor, normalizer: MinMaxNormalizer) -> torch.Tensor:
    """The root's horizontal step p[t+1] - p[t] in metres, (..., T - 1, 2)."""
    rc = slice(HORIZONTAL_ROOT_CHANNELS[0], HORIZONTAL_ROOT_CHANNELS[-1] + 1)
    root = _unnormalised(features, normalizer, rc)
    return root[..., :-1, :] if normalizer.root_velocity else root[..., 1:, :] - root[..., :-1, :]
