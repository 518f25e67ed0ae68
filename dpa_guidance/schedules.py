"""Heuristic transition schedules ``f(u) -> w`` over segment positions, and per-step guidance scales.

A schedule maps the normalised segment position ``u_k = k / (K - 1)`` in [0, 1] to a mixing weight,
with ``f(0) = 0`` (source) and ``f(1) = 1`` (target); along a timeline the position runs from 0 to 1
within each interval between waypoints (:func:`dpa_guidance.timeline.segment_positions`). The paper
compares linear, sigmoid and sine schedules without giving their shapes; the definitions below are this
project's (docs/method.md).

Two schedules are built from data rather than named: :func:`knot_schedule` runs given per-segment weights
(piecewise linear between evenly spaced knots), and the ``calibrated`` schedule (`CALIBRATED_SCHEDULE`) maps a
requested progress profile through a model's measured response (:func:`dpa_guidance.pace.calibrated_schedule`).
Both are callables that :class:`~dpa_guidance.guidance.ScheduleGuidance` runs like the named ones.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Sequence

import torch

Schedule = Callable[[torch.Tensor], torch.Tensor]

SIGMOID_STEEPNESS = 10.0
GuidanceScaleSchedule = Callable[[int, int], float]
"""A per-step guidance scale ``s(step, num_steps)``."""
GUIDANCE_SCALE_SCHEDULES: dict[str, GuidanceScaleSchedule] = {}
"""The named per-step guidance scales, registered by the adapters (`register_guidance_scale`)."""
CALIBRATED_SCHEDULE = "calibrated"
"""The schedule of a requested pace (:mod:`dpa_guidance.pace`): it needs a calibration, so it has no entry in
`SCHEDULES`; :func:`dpa_guidance.pace.calibrated_schedule` builds it."""


def linear_schedule(u: torch.Tensor) -> torch.Tensor:
    """``f(u) = u``."""
    return u.clone()


def sigmoid_schedule(u: torch.Tensor) -> torch.Tensor:
    """Logistic ``z(u) = sigmoid(10 (u - 1/2))`` rescaled so that ``f(0) = 0`` and ``f(1) = 1`` exactly.

    ``z(0)`` and ``z(1)`` are computed as ``z(u)`` is, in u's dtype, so the ends are exactly 0 and 1 (a last weight a
    rounding above 1 would cost the last segment a source prediction it does not use).
    """
    def z(v: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(SIGMOID_STEEPNESS * (v - 0.5))

    z0, z1 = z(torch.tensor([0.0, 1.0], dtype=u.dtype, device=u.device))
    return (z(u) - z0) / (z1 - z0)


def sine_schedule(u: torch.Tensor) -> torch.Tensor:
    """``f(u) = sin(pi u / 2)``: fast departure from the source, slow arrival at the target."""
    return torch.sin(0.5 * math.pi * u)


def cosine_schedule(u: torch.Tensor) -> torch.Tensor:
    """``f(u) = (1 - cos(pi u)) / 2``: slow at both ends."""
    return 0.5 * (1 - torch.cos(math.pi * u))


def step_schedule(u: torch.Tensor) -> torch.Tensor:
    """``f(0) = 0``, else ``f(u) = 1``: the hard switch right after the source, the abrupt reference."""
    return (u > 0).to(u.dtype)


SCHEDULES: dict[str, Schedule] = {
    "linear": linear_schedule,
    "sigmoid": sigmoid_schedule,
    "sine": sine_schedule,
    "cosine": cosine_schedule,
    "step": step_schedule,
}


def piecewise_linear(u: torch.Tensor, knots: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """The piecewise-linear interpolant through ``(knots[i], values[i])`` at u, held constant outside the knots.

    Exact at the knots: a knot gets its value bit for bit (``(1 - t) a + t b`` with t = 0 or 1).

    Args:
        u: points, any shape.
        knots: (n,) strictly increasing, n >= 2.
        values: (n,) values at the knots.

    Returns:
        The interpolated values, shaped like u, in u's dtype.

    Raises:
        ValueError: fewer than 2 knots, knots that do not increase strictly, or values of another length.
    """
    knots = torch.as_tensor(knots, dtype=u.dtype, device=u.device)
    values = torch.as_tensor(values, dtype=u.dtype, device=u.device)
    if knots.dim() != 1 or len(knots) < 2 or values.shape != knots.shape:
        raise ValueError(f"need (n,) knots and (n,) values with n >= 2, got {tuple(knots.shape)} and "
                         f"{tuple(values.shape)}.")
    if not (knots[1:] > knots[:-1]).all():
        raise ValueError(f"`knots` must increase strictly, got {knots.tolist()}.")
    index = (torch.searchsorted(knots, u.contiguous(), right=True) - 1).clamp(0, len(knots) - 2)
    left, right = knots[index], knots[index + 1]
    t = ((u - left) / (right - left)).clamp(0.0, 1.0)
    return (1 - t) * values[index] + t * values[index + 1]


def knot_schedule(weights: Sequence[float]) -> Schedule:
    """The schedule through given weights at evenly spaced positions ``i / (n - 1)``, linear in between.

    With n = K knots every segment of a K-segment run (``k / (K - 1)``) gets exactly its weight; other layouts
    (timelines, streamed windows) interpolate. ``ScheduleGuidance(knot_schedule([0, 0.3, 0.5, 1]))`` runs them.

    Args:
        weights: n >= 2 finite weights.

    Returns:
        The schedule ``f(u)``.

    Raises:
        ValueError: fewer than 2 weights, or a weight that is not finite.
    """
    values = tuple(float(w) for w in weights)
    if len(values) < 2 or not all(math.isfinite(w) for w in values):
        raise ValueError(f"a knot schedule needs at least 2 finite weights, got {list(values)}.")

    def schedule(u: torch.Tensor) -> torch.Tensor:
        knots = torch.linspace(0.0, 1.0, len(values), dtype=u.dtype, device=u.device)
        return piecewise_linear(u, knots, torch.tensor(values, dtype=u.dtype, device=u.device))

    return schedule


def get_schedule(schedule: str | Schedule) -> Schedule:
    """Resolve a schedule name (one of ``SCHEDULES``) or pass a callable through.

    Raises:
        ValueError: an unknown name (listing ``SCHEDULES``), or ``"calibrated"``, which needs a calibration
            (:func:`dpa_guidance.pace.calibrated_schedule` builds it).
    """
    if callable(schedule):
        return schedule
    if schedule == CALIBRATED_SCHEDULE:
        raise ValueError("the 'calibrated' schedule is made from a model's calibration: build it with "
                         "dpa_guidance.pace.calibrated_schedule(calibration, source, target, profile) and pass "
                         "the callable, or use dpa_guidance.pace.CalibratedGuidance.")
    if schedule not in SCHEDULES:
        raise ValueError(f"unknown schedule {schedule!r}; choose one of {tuple(SCHEDULES)} or pass a callable.")
    return SCHEDULES[schedule]


def schedule_name(schedule: str | Schedule) -> str | None:
    """The registered name of a schedule (for configs), or None for a user callable."""
    if isinstance(schedule, str):
        get_schedule(schedule)
        return schedule
    return next((name for name, fn in SCHEDULES.items() if fn is schedule), None)


def schedule_weights(schedule: str | Schedule, num_segments: int, **like) -> torch.Tensor:
    """Weights ``f(k / (K - 1))`` for K segments, (K,), checked to be finite."""
    return apply_schedule(schedule, torch.linspace(0.0, 1.0, num_segments, **like))


def apply_schedule(schedule: str | Schedule, u: torch.Tensor) -> torch.Tensor:
    """Weights ``f(u)`` at segment positions u (K,) in [0, 1], checked to be a finite (K,) tensor."""
    w = get_schedule(schedule)(u)
    if not isinstance(w, torch.Tensor) or w.shape != u.shape:
        raise ValueError(f"a schedule must map a ({len(u)},) tensor to a ({len(u)},) tensor.")
    if not torch.isfinite(w).all():
        raise ValueError(f"schedule {schedule!r} returned non-finite weights {w.tolist()}.")
    return w


def register_guidance_scale(name: str, schedule: GuidanceScaleSchedule) -> None:
    """Name a per-step guidance scale, so that configurations hold it as its name (JSON-serialisable)."""
    if not isinstance(name, str) or not callable(schedule):
        raise TypeError(f"register a guidance scale with a name and a callable, got {name!r}, {schedule!r}")
    GUIDANCE_SCALE_SCHEDULES[name] = schedule


def check_guidance_scale(guidance_scale: float | str) -> float | str:
    """Validate a constant guidance scale or a named per-step schedule."""
    if isinstance(guidance_scale, str):
        if guidance_scale not in GUIDANCE_SCALE_SCHEDULES:
            raise ValueError(f"`guidance_scale` must be a number or one of {tuple(GUIDANCE_SCALE_SCHEDULES)} "
                             f"(`register_guidance_scale` names more), got {guidance_scale!r}.")
        return guidance_scale
    if isinstance(guidance_scale, bool) or not isinstance(guidance_scale, numbers.Real):
        raise TypeError(f"`guidance_scale` must be a number or one of {GUIDANCE_SCALE_SCHEDULES}, "
                        f"got {type(guidance_scale).__name__} {guidance_scale!r}.")
    if not (math.isfinite(float(guidance_scale)) and float(guidance_scale) >= 0):
        raise ValueError(f"`guidance_scale` must be a finite number >= 0 (0: unconditional, 1: conditional, > 1: "
                         f"guided; EDGE uses 2), got {guidance_scale}.")
    return float(guidance_scale)


def guidance_scale_at(guidance_scale: float | str, step: int, num_steps: int) -> float:
    """The guidance scale of denoising step ``step`` of ``num_steps``: a constant, or a registered name's."""
    if isinstance(guidance_scale, str):
        return float(GUIDANCE_SCALE_SCHEDULES[check_guidance_scale(guidance_scale)](step, num_steps))
    return float(guidance_scale)
