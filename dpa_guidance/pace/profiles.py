"""Progress profiles ``tau(u)``: the requested pace over the segment positions u in [0, 1]."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch

from dpa_guidance.schedules import (
    cosine_schedule,
    knot_schedule,
    linear_schedule,
)

__all__ = [
    "DEFAULT_PROFILE",
    "PROFILES",
    "Profile",
    "check_profile",
    "get_profile",
    "parse_profile",
    "power_profile",
    "profile_at",
    "progress_profile",
    "ramp_profile",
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
POWER_PROFILE_POINTS = 33
"""Knots of `power_profile` (linear between them: within 0.01 of ``u^a`` for the exponents of the scorecard)."""
RAMP_HALF_WIDTH = 0.3
"""`ramp_profile`'s default half-width: a ramp over 60 % of the sequence."""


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
