"""A model's response to a fixed weight, its perceived progress ``r(w)`` and the inverse that sets a pace."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from dpa_guidance.pace.profiles import DEFAULT_PROFILE, check_profile, get_profile, profile_at
from dpa_guidance.schedules import (
    piecewise_linear,
)

__all__ = [
    "CalibratedSchedule",
    "MIN_RESPONSE_SPAN",
    "check_response_grid",
    "inverse_response",
    "isotonic_regression",
    "perceived_progress",
    "response_at",
]

MIN_RESPONSE_SPAN = 0.1
"""A pair whose monotone response rises by less than this from w = 0 to w = 1 is one the instrument cannot tell
apart: no pace can be calibrated for it."""


def check_response_grid(weights: Sequence[float]) -> tuple[float, ...]:
    """A calibration grid, checked: at least 2 finite weights, strictly increasing, from 0 to 1.

    Raises:
        ValueError: naming what is wrong.
    """
    grid = tuple(float(w) for w in weights)
    if len(grid) < 2 or not all(math.isfinite(w) for w in grid):
        raise ValueError(f"a calibration grid needs at least 2 finite weights, got {list(grid)}.")
    if grid[0] != 0.0 or grid[-1] != 1.0:
        raise ValueError(f"a calibration grid must run from 0 (the source) to 1 (the target), got {list(grid)}.")
    if any(b <= a for a, b in zip(grid, grid[1:])):
        raise ValueError(f"a calibration grid must increase strictly, got {list(grid)}.")
    return grid


def isotonic_regression(values: Sequence[float], weights: Sequence[float] | None = None) -> torch.Tensor:
    """The non-decreasing sequence closest to `values` in (weighted) least squares: pool adjacent violators.

    Args:
        values: (n,) finite values.
        weights: (n,) positive weights (default all 1).

    Returns:
        (n,) float64, non-decreasing; equal to `values` where they already are.
    """
    y = [float(v) for v in values]
    wts = [1.0] * len(y) if weights is None else [float(v) for v in weights]
    if len(wts) != len(y) or any(not v > 0 for v in wts):
        raise ValueError(f"`weights` must be {len(y)} positive numbers, got {list(wts)}.")
    blocks: list[list[float]] = []  # [mean, weight, count]
    for value, weight in zip(y, wts):
        blocks.append([value, weight, 1])
        while len(blocks) > 1 and blocks[-2][0] > blocks[-1][0]:
            mean_b, weight_b, count_b = blocks.pop()
            mean_a, weight_a, count_a = blocks[-1]
            total = weight_a + weight_b
            blocks[-1] = [(mean_a * weight_a + mean_b * weight_b) / total, total, count_a + count_b]
    return torch.tensor([mean for mean, _, count in blocks for _ in range(count)], dtype=torch.float64)


def perceived_progress(probabilities: Sequence[float], min_span: float = MIN_RESPONSE_SPAN,
                       what: str = "the response") -> torch.Tensor:
    """The perceived progress ``r`` (module docstring) of a measured response ``p`` on a grid from 0 to 1.

    Args:
        probabilities: (G,) the instrument's mean target probability at each grid weight.
        min_span: the least rise ``p(1) - p(0)`` of the monotone response that can be calibrated.
        what: names the response in errors (e.g. the pair).

    Returns:
        (G,) float64, non-decreasing, exactly 0 first and 1 last.

    Raises:
        ValueError: probabilities outside [0, 1] or not finite, or a monotone rise below `min_span`.
    """
    p = torch.as_tensor([float(v) for v in probabilities], dtype=torch.float64)
    if len(p) < 2 or not torch.isfinite(p).all() or (p < 0).any() or (p > 1).any():
        raise ValueError(f"{what} must be at least 2 probabilities in [0, 1], got {p.tolist()}.")
    monotone = isotonic_regression(p)
    span = float(monotone[-1] - monotone[0])
    if span < min_span:
        raise ValueError(f"{what} rises by only {span:.3f} (monotone, from {float(monotone[0]):.3f} at w = 0 to "
                         f"{float(monotone[-1]):.3f} at w = 1), less than {min_span}: the instrument barely tells "
                         "the two classes apart, so no pace can be calibrated for them.")
    progress = (monotone - monotone[0]) / span
    progress[0], progress[-1] = 0.0, 1.0
    return progress


def _response_tensors(weights: Sequence[float], progress: Sequence[float],
                      like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """The grid and the progress as float64 tensors on `like`'s device, checked."""
    grid = torch.tensor(check_response_grid(weights), dtype=torch.float64, device=like.device)
    r = torch.as_tensor(progress, dtype=torch.float64).to(like.device)
    if r.shape != grid.shape or not torch.isfinite(r).all() or r[0] != 0 or r[-1] != 1 or (r[1:] < r[:-1]).any():
        raise ValueError(f"the perceived progress must be {len(grid)} non-decreasing values from 0 to 1 (one per "
                         f"grid weight), got {r.tolist()}.")
    return grid, r


def response_at(weights: Sequence[float], progress: Sequence[float], w: torch.Tensor) -> torch.Tensor:
    """The perceived progress ``r(w)`` at weights w, piecewise linear between the grid points.

    Args:
        weights: (G,) the grid, from 0 to 1 (`check_response_grid`).
        progress: (G,) r at the grid (`perceived_progress`).
        w: weights in [0, 1], any shape.

    Returns:
        r(w), shaped like w, in w's dtype.
    """
    grid, r = _response_tensors(weights, progress, w)
    return piecewise_linear(w.to(torch.float64), grid, r).to(w.dtype)


def inverse_response(weights: Sequence[float], progress: Sequence[float], tau: torch.Tensor) -> torch.Tensor:
    """The weights ``r^-1(tau)`` that the response perceives as progress tau (the generalised inverse).

    ``r^-1(tau) = min {w : r(w) >= tau}`` on the piecewise-linear r for 0 < tau < 1; tau <= 0 gives 0 and tau >= 1
    gives 1 (the source and target pins). ``r(r^-1(tau)) = tau`` for every tau in [0, 1].

    Args:
        weights: (G,) the grid, from 0 to 1.
        progress: (G,) r at the grid: non-decreasing from 0 to 1.
        tau: requested progress, any shape.

    Returns:
        Weights in [0, 1], shaped like tau, in tau's dtype.
    """
    grid, r = _response_tensors(weights, progress, tau)
    t = tau.to(torch.float64)
    upper = torch.searchsorted(r, t.contiguous(), right=False).clamp(1, len(r) - 1)  # first r[i] >= tau
    r0, r1, w0, w1 = r[upper - 1], r[upper], grid[upper - 1], grid[upper]
    fraction = ((t - r0) / torch.where(r1 > r0, r1 - r0, torch.ones_like(r1))).clamp(0.0, 1.0)
    w = w0 + fraction * (w1 - w0)
    w = torch.where(t <= 0, torch.zeros_like(w), torch.where(t >= 1, torch.ones_like(w), w))
    return w.to(tau.dtype)


@dataclass(frozen=True)
class CalibratedSchedule:
    """The calibrated schedule ``w(u) = r^-1(tau(u))`` of one class pair: a callable schedule ``f(u) -> w``.

    ``ScheduleGuidance(CalibratedSchedule(...))`` runs it (a custom schedule, which a config cannot hold);
    :class:`CalibratedGuidance` holds the same in its configuration.

    Attributes:
        weights: (G,) the calibration grid, from 0 to 1.
        progress: (G,) the pair's perceived progress r at the grid (`perceived_progress`).
        profile: the requested progress profile, a name of `PROFILES` or values (`check_profile`).
    """

    weights: tuple[float, ...]
    progress: tuple[float, ...]
    profile: str | tuple[float, ...] = DEFAULT_PROFILE

    def __post_init__(self) -> None:
        object.__setattr__(self, "weights", check_response_grid(self.weights))
        object.__setattr__(self, "progress", tuple(float(v) for v in self.progress))
        _response_tensors(self.weights, self.progress, torch.zeros(()))
        profile = self.profile if isinstance(self.profile, str) else check_profile(self.profile)
        get_profile(profile)
        object.__setattr__(self, "profile", profile)

    def __call__(self, u: torch.Tensor) -> torch.Tensor:
        """Weights (K,) at segment positions u (K,) in [0, 1]."""
        return inverse_response(self.weights, self.progress, profile_at(self.profile, u))
