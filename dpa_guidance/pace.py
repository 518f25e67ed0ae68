"""Pace: how fast a transition is perceived to change domain, and the calibrated schedule that sets it.

The pace of a transition is what an instrument perceives, not the mixing weights: a model may read blends up to
w = 1/2 as the source. A *calibration* measures the model's response once: for a class pair (s, t), the
instrument's mean target probability ``p_st(w)`` of single segments sampled at a fixed weight w (the mix of
:mod:`dpa_guidance.energy`, Eq. 3, with every ``w_k = w``) on a grid ``0 = w_0 < w_1 < ... < w_G = 1``.
Monotone-ised (isotonic regression, pool-adjacent-violators: sampling noise may make it dip) and normalised,
it is the *perceived progress*

    r(w) = (p(w) - p(0)) / (p(1) - p(0)),   piecewise linear between the grid points, r(0) = 0, r(1) = 1.

A *progress profile* ``tau(u)`` over the segment positions u in [0, 1] (:data:`PROFILES`: ``"linear"``, the
default, or ``"ease-in-out"``; or a list of values at evenly spaced positions) is the requested pace. The
*calibrated schedule* is the inverse response of the profile,

    w(u) = r^-1(tau(u)),   r^-1(tau) = min {w : r(w) >= tau}   for 0 < tau < 1,   r^-1(0) = 0,  r^-1(1) = 1,

the generalised inverse (a flat run of r, such as the blends a model reads as the source, is skipped: the
least weight that reaches the requested progress). Its ends stay the pins, source and target.
:class:`CalibratedSchedule` is that schedule as a callable that :class:`~dpa_guidance.guidance.ScheduleGuidance`
runs; :class:`CalibratedGuidance` is the same guider with the response in its configuration (saved and named
``"calibrated"``). :func:`measure_response` measures a response with a sampler and an instrument.

*M-DPA at a pace* (:class:`CalibratedControlEnergyGuidance`): the optimiser is given the calibrated weights
``w_ref_k = r^-1(tau(u_k))`` of the requested profile and solves, still exactly per step (or with Adam),

    min_w  J(w) + prior_weight * sum_k (w_k - w_ref_k)^2,

J the paper's objective (control energy and overlap cost, :mod:`dpa_guidance.energy`), starting from ``w_ref``
(``init = "reference"``), so that the exact solver's trust region is centred on the requested pace rather than on
the linear ramp. The prior weight `DEFAULT_PACE_PRIOR_WEIGHT` is of the order of J's own curvature per segment at
the evaluation's knobs (``lam = 10``, ``ddim`` weighting; the check is in its docstring): the optimiser may trade
the pace for energy and overlap about as much as it keeps it. Without a pace,
:class:`~dpa_guidance.guidance.ControlEnergyGuidance` is the paper's objective as it stands. Two one-parameter
families of profiles: :func:`ramp_profile`, a ramp of fixed slope that crosses one half at its centre ``u = c`` (the
scorecard's knob), and :func:`power_profile`, ``tau(u) = u^a``, which crosses one half at ``u = 2^(-1/a)``
(``a = 1``: linear).
"""

from __future__ import annotations

import functools
import inspect
import json
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import torch
from diffusers.configuration_utils import register_to_config

from .guidance import ControlEnergyGuidance, ScheduleGuidance
from .sampling import LongRangeSampler
from .schedules import CALIBRATED_SCHEDULE, cosine_schedule, knot_schedule, linear_schedule, piecewise_linear
from .timeline import resolve_positions

__all__ = [
    "CALIBRATION_FORMAT",
    "DEFAULT_PACE_PRIOR_WEIGHT",
    "DEFAULT_PROFILE",
    "PACE_INIT",
    "MIN_RESPONSE_SPAN",
    "PROFILES",
    "Profile",
    "CalibratedControlEnergyGuidance",
    "CalibratedGuidance",
    "CalibratedSchedule",
    "Calibration",
    "calibrated_schedule",
    "check_profile",
    "check_response_grid",
    "get_profile",
    "inverse_response",
    "isotonic_regression",
    "measure_response",
    "parse_profile",
    "perceived_progress",
    "power_profile",
    "profile_at",
    "progress_profile",
    "ramp_profile",
    "response_at",
    "sample_fixed_weights",
]

Profile = str | Sequence[float]
"""A progress profile: a name of `PROFILES`, or values at evenly spaced positions (see `check_profile`)."""


def ease_in_out_profile(u: torch.Tensor) -> torch.Tensor:
    """``tau(u) = (1 - cos(pi u)) / 2``: slow to leave the source, fastest midway, slow into the target."""
    return cosine_schedule(u)


PROFILES: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "linear": linear_schedule,  # tau(u) = u: perceived progress linear in time
    "ease-in-out": ease_in_out_profile,
}
"""The named progress profiles ``tau(u)``."""
DEFAULT_PROFILE = "linear"
MIN_RESPONSE_SPAN = 0.1
"""A pair whose monotone response rises by less than this from w = 0 to w = 1 is one the instrument cannot tell
apart: no pace can be calibrated for it."""
CALIBRATION_FORMAT = "dpa-guidance/calibration"
CALIBRATION_VERSION = 1
DEFAULT_PACE_PRIOR_WEIGHT = 2.5
"""`CalibratedControlEnergyGuidance`'s prior weight: about the median curvature of J per interior segment.

The check that chose it: the shipped EDGE model, everyday -> dance, 2 sequences, 50 DDIM steps at the evaluation's
knobs (``lam = 10``, ``ddim`` weighting, crossfade), gives J's diagonal ``Q_kk`` (J = w^T Q w + ...) at 1.2 .. 11.6
over the steps, median 2.4. At 2.5 the prior and J pull about equally at the typical step: J dominates the first,
noisiest steps (Q_kk ~ 10), the prior the last ones (Q_kk ~ 1.2), where the content is settled and only the pace is
left to keep. The knob is ``prior_weight`` (`dpa_edge.methods.MDPAOptions`)."""
PACE_INIT = "reference"
"""`CalibratedControlEnergyGuidance`'s initial weights: the calibrated weights of the requested profile."""
POWER_PROFILE_POINTS = 33
"""Knots of `power_profile` (linear between them: within 0.01 of ``u^a`` for the exponents of the scorecard)."""
RAMP_HALF_WIDTH = 0.3
"""`ramp_profile`'s default half-width: a ramp over 60 % of the sequence."""
_NUMBER = r"-?\d+(?:\.\d+)?(?:[eE][+-]?\d+)?"
_NUMBER_LIST = re.compile(rf"\[\s*({_NUMBER}(?:,\s*{_NUMBER})*)\s*\]")
"""A JSON list of numbers, which `Calibration.save` writes on one line."""


# ---------------------------------------------------------------------------------------------- profiles


def check_profile(values: Sequence[float]) -> tuple[float, ...]:
    """A user's progress profile, checked: at least 2 finite values, non-decreasing, from 0 to 1.

    Args:
        values: tau at evenly spaced positions ``i / (n - 1)`` (n = K gives one value per segment).

    Returns:
        The values as floats.

    Raises:
        ValueError: naming what is wrong (too few, not finite, not starting at 0 or ending at 1, decreasing).
    """
    try:
        tau = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise ValueError(f"a progress profile must be numbers, got {values!r}.") from None
    if len(tau) < 2:
        raise ValueError(f"a progress profile needs at least 2 values (from 0 to 1), got {list(tau)}.")
    if not all(math.isfinite(v) for v in tau):
        raise ValueError(f"a progress profile must be finite, got {list(tau)}.")
    if tau[0] != 0.0 or tau[-1] != 1.0:
        raise ValueError(f"a progress profile must run from 0 (the source) to 1 (the target), got {tau[0]} .. "
                         f"{tau[-1]} in {list(tau)}.")
    drops = [i for i in range(1, len(tau)) if tau[i] < tau[i - 1]]
    if drops:
        i = drops[0]
        raise ValueError(f"a progress profile must be non-decreasing, but value {i} ({tau[i]}) is below value "
                         f"{i - 1} ({tau[i - 1]}) in {list(tau)}.")
    return tau


def power_profile(exponent: float, points: int = POWER_PROFILE_POINTS) -> tuple[float, ...]:
    """The profile ``tau(u) = u^a`` at `points` evenly spaced positions: it crosses 1/2 at ``u = 2^(-1/a)``.

    ``a < 1`` reaches the target's half early (a fast pace), ``a > 1`` late; ``a = 1`` is ``"linear"``.

    Raises:
        ValueError: an exponent that is not a finite number > 0, or fewer than 2 points.
    """
    a = float(exponent)
    if not (math.isfinite(a) and a > 0):
        raise ValueError(f"a power profile's exponent must be a finite number > 0, got {exponent!r}.")
    if int(points) < 2:
        raise ValueError(f"a power profile needs at least 2 points, got {points}.")
    n = int(points) - 1
    return check_profile([0.0] + [(i / n) ** a for i in range(1, n)] + [1.0])


def ramp_profile(centre: float, half_width: float = RAMP_HALF_WIDTH,
                 points: int = POWER_PROFILE_POINTS) -> tuple[float, ...]:
    """The profile ``tau(u) = clamp(1/2 + (u - c) / (2 h), 0, 1)`` at `points` evenly spaced positions.

    A linear ramp that crosses 1/2 at ``u = c`` (the centre), from the source at ``c - h`` to the target at
    ``c + h``: moving c moves the pace and nothing else (its slope stays ``1 / (2 h)``). A centre within h of an
    end cuts the ramp there: the profile still starts at 0 and ends at 1 (its first and last values are the source
    and the target, the segments a transition pins).

    Raises:
        ValueError: a half-width outside (0, 1/2], a centre outside [0, 1], or fewer than 2 points.
    """
    c, h = float(centre), float(half_width)
    if not (math.isfinite(h) and 0.0 < h <= 0.5):
        raise ValueError(f"a ramp profile's half-width must be in (0, 0.5], got {half_width!r}.")
    if not (math.isfinite(c) and 0.0 <= c <= 1.0):
        raise ValueError(f"a ramp profile's centre must be in [0, 1], got {centre!r}.")
    if int(points) < 2:
        raise ValueError(f"a ramp profile needs at least 2 points, got {points}.")
    n = int(points) - 1
    inner = [min(1.0, max(0.0, 0.5 + (i / n - c) / (2.0 * h))) for i in range(1, n)]
    return check_profile([0.0, *inner, 1.0])


def parse_profile(text: str) -> str | tuple[float, ...]:
    """A profile from text: a name of `PROFILES`, or comma-separated values (``"0,0.1,0.5,1"``, checked).

    Raises:
        ValueError: an unknown name (listing `PROFILES`), a value that is not a number, or a bad list
            (`check_profile`).
    """
    text = text.strip()
    if "," not in text:
        get_profile(text)
        return text
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"a progress profile is a name ({', '.join(PROFILES)}) or comma-separated numbers, "
                         f"got {text!r}.") from None
    return check_profile(values)


def get_profile(profile: Profile) -> Callable[[torch.Tensor], torch.Tensor]:
    """The profile ``tau(u)`` of a name of `PROFILES` or of values at evenly spaced positions (linear between).

    Raises:
        ValueError: an unknown name (listing `PROFILES`) or values that `check_profile` refuses.
    """
    if isinstance(profile, str):
        if profile not in PROFILES:
            raise ValueError(f"unknown progress profile {profile!r}; choose one of: {', '.join(PROFILES)}, or "
                             "give values from 0 to 1 (non-decreasing).")
        return PROFILES[profile]
    return knot_schedule(check_profile(profile))


def profile_at(profile: Profile, u: torch.Tensor) -> torch.Tensor:
    """``tau(u)`` at segment positions u in [0, 1], checked to be finite and in [0, 1]."""
    tau = get_profile(profile)(u)
    if not torch.isfinite(tau).all() or (tau < 0).any() or (tau > 1).any():
        raise ValueError(f"progress profile {profile!r} must give values in [0, 1], got {tau.tolist()}.")
    return tau


def progress_profile(profile: Profile, num_segments: int, **like) -> torch.Tensor:
    """The requested progress ``tau_k = tau(k / (K - 1))`` of K >= 2 segments, (K,).

    Args:
        profile: a name of `PROFILES` or values (`check_profile`).
        num_segments: K.
        like: ``dtype`` and ``device``.

    Raises:
        ValueError: K < 2, an unknown name, a bad list.
    """
    if int(num_segments) < 2:
        raise ValueError(f"`num_segments` must be >= 2 (the source and the target), got {num_segments}.")
    return profile_at(profile, torch.linspace(0.0, 1.0, int(num_segments), **like))


# ---------------------------------------------------------------------------------------------- responses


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


# ---------------------------------------------------------------------------------------------- calibrations


@dataclass(frozen=True)
class Calibration:
    """A model's measured response per class pair, with what it was measured with (read and written as JSON).

    Attributes:
        weights: (G,) the grid of fixed weights, from 0 to 1 (`check_response_grid`).
        probabilities: ``{(source, target): (G,) mean target probability}``, as measured (not monotone-ised).
        standard_errors: the same keys, the standard error of each mean (empty: not recorded).
        metadata: what a reader needs to trust it: the instrument, the sampler, samples and seeds, the model's
            identity, the cost (free-form JSON values; the adapter's `dpa_edge.calibration` says which).

    Raises:
        ValueError: a bad grid, a pair with its source as its target, a response of another length or outside
            [0, 1], standard errors for other pairs or of another length.
    """

    weights: tuple[float, ...]
    probabilities: Mapping[tuple[str, str], tuple[float, ...]]
    standard_errors: Mapping[tuple[str, str], tuple[float, ...]] = field(default_factory=dict)
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        grid = check_response_grid(self.weights)
        object.__setattr__(self, "weights", grid)
        probabilities = {}
        for pair, values in self.probabilities.items():
            source, target = _pair(pair)
            p = tuple(float(v) for v in values)
            if len(p) != len(grid) or not all(0.0 <= v <= 1.0 for v in p):  # NaN fails both comparisons
                raise ValueError(f"the response of {source} -> {target} must be {len(grid)} probabilities in "
                                 f"[0, 1] (one per grid weight), got {list(p)}.")
            probabilities[(source, target)] = p
        if not probabilities:
            raise ValueError("a calibration needs the response of at least one class pair.")
        errors = {}
        for pair, values in self.standard_errors.items():
            pair = _pair(pair)
            e = tuple(float(v) for v in values)
            if pair not in probabilities or len(e) != len(grid) or not all(v >= 0 for v in e):
                raise ValueError(f"standard errors of {pair[0]} -> {pair[1]} must be {len(grid)} numbers >= 0 for "
                                 "a pair with a response.")
            errors[pair] = e
        object.__setattr__(self, "probabilities", probabilities)
        object.__setattr__(self, "standard_errors", errors)
        object.__setattr__(self, "metadata", dict(self.metadata))

    @property
    def pairs(self) -> tuple[tuple[str, str], ...]:
        """The calibrated (source, target) pairs, in the order measured."""
        return tuple(self.probabilities)

    def _probabilities(self, source: str, target: str) -> tuple[float, ...]:
        pair = (source, target)
        if pair not in self.probabilities:
            held = ", ".join(f"{s} -> {t}" for s, t in self.pairs)
            raise ValueError(f"the calibration has no response for {source} -> {target}; it holds: {held}.")
        return self.probabilities[pair]

    def response(self, source: str, target: str) -> torch.Tensor:
        """(G,) the pair's monotone-ised response ``p(w)`` (isotonic regression of the measured means)."""
        return isotonic_regression(self._probabilities(source, target))

    def progress(self, source: str, target: str, min_span: float = MIN_RESPONSE_SPAN) -> torch.Tensor:
        """(G,) the pair's perceived progress r at the grid (`perceived_progress`)."""
        return perceived_progress(self._probabilities(source, target), min_span, f"the response of {source} -> "
                                                                                  f"{target}")  # fmt: skip

    def schedule(self, source: str, target: str, profile: Profile = DEFAULT_PROFILE) -> CalibratedSchedule:
        """The calibrated schedule of the pair for the requested profile."""
        return CalibratedSchedule(self.weights, tuple(self.progress(source, target).tolist()), _profile(profile))

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of `save` (``format``, ``version``, ``weights``, ``pairs``, ``metadata``)."""
        pairs = []
        for (source, target), p in self.probabilities.items():
            entry: dict[str, Any] = {"source": source, "target": target, "target_probability": list(p)}
            if (source, target) in self.standard_errors:
                entry["standard_error"] = list(self.standard_errors[(source, target)])
            pairs.append(entry)
        return {"format": CALIBRATION_FORMAT, "version": CALIBRATION_VERSION, "weights": list(self.weights),
                "pairs": pairs, "metadata": dict(self.metadata)}  # fmt: skip

    @classmethod
    def from_dict(cls, data: Any, origin: str = "the calibration") -> Calibration:
        """A calibration from the JSON object of `to_dict`; `origin` (e.g. the file) names it in errors.

        Raises:
            ValueError: naming `origin` and the problem (not this format or version, missing or malformed keys,
                the checks of the class).
        """
        if not isinstance(data, dict) or data.get("format") != CALIBRATION_FORMAT:
            raise ValueError(f"{origin} is not a calibration: a JSON object with \"format\": "
                             f"{CALIBRATION_FORMAT!r} is expected.")
        if data.get("version") != CALIBRATION_VERSION:
            raise ValueError(f"{origin} has calibration version {data.get('version')!r}; this dpa-guidance reads "
                             f"version {CALIBRATION_VERSION}: calibrate again.")
        try:
            pairs = data["pairs"]
            if not isinstance(pairs, list) or not all(isinstance(entry, dict) for entry in pairs):
                raise ValueError("\"pairs\" must be a list of objects")
            probabilities = {(e["source"], e["target"]): e["target_probability"] for e in pairs}
            if len(probabilities) != len(pairs):
                raise ValueError("a (source, target) pair is listed twice")
            errors = {(e["source"], e["target"]): e["standard_error"] for e in pairs if "standard_error" in e}
            metadata = data.get("metadata", {})
            if not isinstance(metadata, dict):
                raise ValueError("\"metadata\" must be an object")
            return cls(data["weights"], probabilities, errors, metadata)
        except KeyError as error:
            raise ValueError(f"{origin} is incomplete: missing {error}.") from None
        except (TypeError, ValueError) as error:
            raise ValueError(f"{origin} is malformed: {error}") from None

    def save(self, path: str | Path) -> Path:
        """Write the calibration as JSON to `path` (its folder must exist); returns the path."""
        path = Path(path)
        text = json.dumps(self.to_dict(), indent=1)
        path.write_text(_NUMBER_LIST.sub(lambda m: "[" + " ".join(m.group(1).split()) + "]", text) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read a calibration that `save` wrote.

        Raises:
            FileNotFoundError: no such file.
            ValueError: naming the file: not JSON, or not a valid calibration (`from_dict`).
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no calibration file {str(path)!r}")
        try:
            data = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise ValueError(f"{path} is not valid JSON ({error}): it cannot be a calibration.") from None
        return cls.from_dict(data, str(path))


def calibrated_schedule(calibration: Calibration, source: str, target: str,
                        profile: Profile = DEFAULT_PROFILE) -> CalibratedSchedule:  # fmt: skip
    """The calibrated schedule ``w(u) = r^-1(tau(u))`` of (source, target) (`Calibration.schedule`)."""
    return calibration.schedule(source, target, profile)


def _pair(pair: Any) -> tuple[str, str]:
    """A (source, target) pair of distinct class names."""
    if not (isinstance(pair, (tuple, list)) and len(pair) == 2 and all(isinstance(c, str) and c for c in pair)):
        raise ValueError(f"a calibrated pair must be two class names (source, target), got {pair!r}.")
    if pair[0] == pair[1]:
        raise ValueError(f"a calibrated pair must have two different classes, got {pair[0]} -> {pair[1]}.")
    return str(pair[0]), str(pair[1])


def _profile(profile: Profile) -> str | tuple[float, ...]:
    """A profile in its stored form: a known name, or checked values."""
    if isinstance(profile, str):
        get_profile(profile)
        return profile
    return check_profile(profile)


# ---------------------------------------------------------------------------------------------- the guider


def _with_arguments_of(parent: type) -> Callable[[Callable], Callable]:
    """Decorate a guider's ``__init__(self, <own arguments>, *, <overrides>, **options)`` to take `parent`'s too.

    Its signature, which diffusers' ``register_to_config`` reads both to register the configuration and (in
    ``from_config``) to rebuild it, is the own arguments, then `parent`'s by keyword in `parent`'s order, with the
    keyword-only ones that the subclass declares (another default, a fixed value) in their place. A call is checked
    against it and reaches ``__init__`` with every argument, defaults included, so that ``options`` hands the parent
    its whole argument list: that list is written once, in the parent.
    """
    inherited = list(inspect.signature(parent.__init__).parameters.values())[1:]

    def decorate(init: Callable) -> Callable:
        own = inspect.signature(init).parameters
        overrides = {name: p for name, p in own.items() if p.kind is p.KEYWORD_ONLY}
        params = [p for p in own.values() if p.kind is p.POSITIONAL_OR_KEYWORD]
        params += [overrides.pop(p.name, p.replace(kind=p.KEYWORD_ONLY)) for p in inherited]
        if overrides:
            raise TypeError(f"{init.__qualname__} overrides arguments {sorted(overrides)} that "
                            f"{parent.__name__} does not take.")
        signature = inspect.Signature(params)

        @functools.wraps(init)
        def init_with_arguments(self, *args, **kwargs):
            try:
                bound = signature.bind(self, *args, **kwargs)
            except TypeError as error:
                raise TypeError(f"{init.__qualname__}() {error}") from None
            bound.apply_defaults()
            init(*bound.args, **bound.kwargs)

        init_with_arguments.__signature__ = signature
        return init_with_arguments

    return decorate


def _configured_pace(response_weights: Sequence[float], response_progress: Sequence[float],
                     profile: Profile) -> CalibratedSchedule:  # fmt: skip
    """The `CalibratedSchedule` of a pace guider's configuration entries."""
    return CalibratedSchedule(tuple(response_weights), tuple(response_progress),
                              profile if isinstance(profile, str) else tuple(profile))


_Paced = TypeVar("_Paced", bound="_PacedGuider")


class _PacedGuider:
    """What the two pace guiders share: a `CalibratedSchedule` held in the configuration (response and profile)."""

    _pace: CalibratedSchedule

    def _register_pace(self, pace: CalibratedSchedule, **entries: Any) -> None:
        """Keep `pace` and write it (and `entries`) into the configuration in its stored form."""
        self._pace = pace
        self.register_to_config(**entries, response_weights=list(pace.weights), response_progress=list(pace.progress),
                                profile=pace.profile if isinstance(pace.profile, str) else list(pace.profile))

    @classmethod
    def from_schedule(cls: type[_Paced], pace: CalibratedSchedule, **options: Any) -> _Paced:
        """The guider of a `CalibratedSchedule`; `options` are the other arguments (guidance_scale, lam, ...)."""
        return cls(response_weights=pace.weights, response_progress=pace.progress, profile=pace.profile, **options)

    @property
    def pace(self) -> CalibratedSchedule:
        """The calibrated schedule of the requested profile (the schedule run, or the prior's reference)."""
        return self._pace


class CalibratedGuidance(_PacedGuider, ScheduleGuidance):
    """The calibrated schedule as a guider: :class:`ScheduleGuidance` running `CalibratedSchedule`.

    Its configuration holds the pair's response and the profile, so it saves, loads and copies (``new``) like
    the named schedules, with ``schedule = "calibrated"``. Along a timeline every interval runs the same curve.

    Args:
        response_weights: (G,) the calibration grid, from 0 to 1.
        response_progress: (G,) the pair's perceived progress (`Calibration.progress`).
        profile: the requested progress profile (a name of `PROFILES` or values).
        schedule: always ``"calibrated"`` (kept so that the configuration names the schedule).
        options: :class:`ScheduleGuidance`'s other arguments (guidance_scale, lam, stitching, ...), by keyword.
    """

    @register_to_config
    @_with_arguments_of(ScheduleGuidance)
    def __init__(
        self,
        response_weights: Sequence[float] = (0.0, 1.0),
        response_progress: Sequence[float] = (0.0, 1.0),
        profile: str | Sequence[float] = DEFAULT_PROFILE,
        *,
        schedule: str = CALIBRATED_SCHEDULE,
        **options: Any,
    ):
        if schedule != CALIBRATED_SCHEDULE:
            raise ValueError(f"a CalibratedGuidance runs the {CALIBRATED_SCHEDULE!r} schedule, got {schedule!r}: "
                             "use ScheduleGuidance for the others.")
        pace = _configured_pace(response_weights, response_progress, profile)
        super().__init__(schedule=pace, **options)
        self._register_pace(pace, schedule=CALIBRATED_SCHEDULE)


class CalibratedControlEnergyGuidance(_PacedGuider, ControlEnergyGuidance):
    """M-DPA at a requested pace: the paper's objective plus a prior toward the calibrated weights (module docstring).

    Per step it solves ``min_w J(w) + prior_weight * sum_k (w_k - w_ref_k)^2`` with the configured solver
    (``"exact"``: the box QP, exactly; ``"adam"``: the paper's steps), where ``w_ref_k = r^-1(tau(u_k))`` is the
    calibrated schedule of the profile at the segments' positions (along a timeline: per interval, as the
    schedules run). With ``init = "reference"`` (`PACE_INIT`, the default) the solver starts from ``w_ref`` and the
    exact solver's trust region is ``|w - w_ref| <= trust_region``; the other inits of
    :class:`~dpa_guidance.guidance.ControlEnergyGuidance` are accepted too. The configuration holds the response
    and the profile (``reference_schedule = "calibrated"``), so the guider saves, loads and copies (``new``).

    Args:
        response_weights: (G,) the calibration grid, from 0 to 1.
        response_progress: (G,) the pair's perceived progress (`Calibration.progress`).
        profile: the requested progress profile (a name of `PROFILES` or values).
        init: ``"reference"`` (default) or an init of ControlEnergyGuidance.
        reference_schedule: always ``"calibrated"`` (kept so that the configuration names the reference).
        prior_weight: the prior's weight (default `DEFAULT_PACE_PRIOR_WEIGHT`; 0: the trust region alone keeps
            the pace).
        options: :class:`~dpa_guidance.guidance.ControlEnergyGuidance`'s other arguments (guidance_scale, lam,
            solver, trust_region, stitching, ...), by keyword.
    """

    @register_to_config
    @_with_arguments_of(ControlEnergyGuidance)
    def __init__(
        self,
        response_weights: Sequence[float] = (0.0, 1.0),
        response_progress: Sequence[float] = (0.0, 1.0),
        profile: str | Sequence[float] = DEFAULT_PROFILE,
        *,
        init: str = PACE_INIT,
        reference_schedule: str = CALIBRATED_SCHEDULE,
        prior_weight: float = DEFAULT_PACE_PRIOR_WEIGHT,
        **options: Any,
    ):
        if reference_schedule != CALIBRATED_SCHEDULE:
            raise ValueError(f"a CalibratedControlEnergyGuidance's reference is the {CALIBRATED_SCHEDULE!r} schedule, "
                             f"got {reference_schedule!r}: use ControlEnergyGuidance for a named reference.")
        pace = _configured_pace(response_weights, response_progress, profile)
        super().__init__(init="ramp" if init == PACE_INIT else init, reference_schedule="linear",
                         prior_weight=prior_weight, **options)
        self._register_pace(pace, reference_schedule=CALIBRATED_SCHEDULE, init=init)

    def reference_weights(self, num_segments: int, *, pins: Mapping[int, float] | None = None,
                          positions: torch.Tensor | None = None, **like) -> torch.Tensor:
        """``w_ref`` (K,) at the segments' positions (default: per interval of ``pins``)."""
        u = resolve_positions(pins, num_segments, positions, dtype=torch.float64)
        return self._pace(u).to(**like)

    def _problem_options(self, pins, num_segments, positions) -> dict:
        """Soft pins and the prior toward the calibrated weights."""
        w_ref = None
        if self.config.prior_weight > 0:
            w_ref = self.reference_weights(num_segments, pins=pins, positions=positions)
        return {"pin_weight": self.config.pin_weight, "prior_weight": self.config.prior_weight, "w_ref": w_ref}

    def init_weights(self, batch_size: int, num_segments: int, generator=None, *,
                     pins: Mapping[int, float] | None = None, positions: torch.Tensor | None = None,
                     **like) -> torch.Tensor:
        """``w_ref`` as (B, K) for ``init = "reference"``, else ControlEnergyGuidance's init."""
        if self.config.init != PACE_INIT:
            return super().init_weights(batch_size, num_segments, generator, pins=pins, positions=positions, **like)
        return self.reference_weights(num_segments, pins=pins, positions=positions, **like).expand(
            batch_size, num_segments).clone()


# ---------------------------------------------------------------------------------------------- measuring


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
        guidance_scale: the CFG weight s (or ``"edge_ramp"``).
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
