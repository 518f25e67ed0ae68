"""Measuring a response: segments sampled at fixed weights, read by an instrument."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import torch

from dpa_guidance.guidance import ScheduleGuidance
from dpa_guidance.pace.response import check_response_grid
from dpa_guidance.sampling import LongRangeSampler
from dpa_guidance.schedules import (
    knot_schedule,
)

__all__ = [
    "measure_response",
    "sample_fixed_weights",
]



def sample_fixed_weights(sampler: LongRangeSampler, weights: Sequence[float], samples: int, *, source: torch.Tensor,
                         target: torch.Tensor, null: torch.Tensor, feature_dim: int | Sequence[int],
                         guidance_scale: float | str = 2.0, num_inference_steps: int = 50, eta: float = 0.0,
                         generator: torch.Generator | None = None, progress: bool = False) -> torch.Tensor:
    """Single segments sampled at fixed weights: ``samples`` of each weight, in one batched sampler call.

    The sampler runs G = len(weights) segments per sequence with `knot_schedule` putting weight ``weights[g]``
    on segment g at every step; without overlap the segments are independent, so each is a single segment of
    the mix ``U + s ((1 - w) (A - U) + w (B - U))``.

    Args:
        sampler: a `LongRangeSampler` with ``overlap = 0``.
        weights: G >= 2 fixed weights.
        samples: sequences (segments per weight) S >= 1.
        source: the source condition (as `LongRangeSampler.sample` takes it).
        target: the target condition.
        null: the unconditional condition.
        feature_dim: a frame's feature shape.
        guidance_scale: the CFG weight s (or a registered per-step scale's name).
        num_inference_steps: denoising steps.
        eta: DDIM noise (EDGE: 1).
        generator: seeds the initial and the per-step noise.
        progress: show a progress bar.

    Returns:
        (S, G, L, *F) the segments.

    Raises:
        ValueError: a sampler with overlap, fewer than 2 weights or 1 sample.
    """
    if sampler.overlap != 0:
        raise ValueError(f"single segments need a sampler without overlap (overlap=0), got overlap={sampler.overlap}"
                         ": overlapping segments would share frames.")
    if int(samples) < 1:
        raise ValueError(f"`samples` must be >= 1, got {samples}.")
    guidance = ScheduleGuidance(knot_schedule(weights), guidance_scale=guidance_scale)
    result = sampler.sample(source, target, null, num_segments=len(weights), batch_size=int(samples),
                            feature_dim=feature_dim, guidance=guidance, num_inference_steps=num_inference_steps,
                            eta=eta, generator=generator, progress=progress)  # fmt: skip
    return result.segments


def measure_response(sampler: LongRangeSampler, perceive: Callable[[torch.Tensor], torch.Tensor],
                     weights: Sequence[float], samples: int, **sampling: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """The response at fixed weights: the instrument's mean target probability and its standard error.

    Args:
        sampler: a `LongRangeSampler` with ``overlap = 0``.
        perceive: the instrument: (N, L, *F) segments -> (N,) target probabilities in [0, 1].
        weights: the grid (G,), from 0 to 1 (`check_response_grid`).
        samples: segments per weight S >= 1.
        sampling: the keyword arguments of `sample_fixed_weights` (conditions, feature_dim, guidance scale,
            steps, eta, generator, progress).

    Returns:
        ``(mean (G,), standard_error (G,))`` float64; the standard error is 0 for S = 1.

    Raises:
        ValueError: a bad grid, or an instrument that returns other than N probabilities in [0, 1].
    """
    grid = check_response_grid(weights)
    segments = sample_fixed_weights(sampler, grid, samples, **sampling)
    S, G = segments.shape[:2]
    probabilities = torch.as_tensor(perceive(segments.flatten(0, 1))).to(torch.float64)
    if probabilities.shape != (S * G,) or not ((probabilities >= 0) & (probabilities <= 1)).all():
        raise ValueError(f"the instrument must map {S * G} segments to {S * G} probabilities in [0, 1], got shape "
                         f"{tuple(probabilities.shape)}.")
    p = probabilities.reshape(S, G)
    error = p.std(dim=0) / math.sqrt(S) if S > 1 else torch.zeros(G, dtype=torch.float64)
    return p.mean(dim=0), error
