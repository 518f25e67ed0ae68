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

from dpa_guidance.pace.calibration import CALIBRATION_FORMAT, CALIBRATION_VERSION, Calibration, calibrated_schedule
from dpa_guidance.pace.guiders import (
    DEFAULT_PACE_PRIOR_WEIGHT,
    PACE_INIT,
    CalibratedControlEnergyGuidance,
    CalibratedGuidance,
)
from dpa_guidance.pace.measure import measure_response, sample_fixed_weights
from dpa_guidance.pace.profiles import (
    DEFAULT_PROFILE,
    POWER_PROFILE_POINTS,
    PROFILES,
    RAMP_HALF_WIDTH,
    Profile,
    check_profile,
    ease_in_out_profile,
    get_profile,
    parse_profile,
    power_profile,
    profile_at,
    progress_profile,
    ramp_profile,
)
from dpa_guidance.pace.response import (
    MIN_RESPONSE_SPAN,
    CalibratedSchedule,
    check_response_grid,
    inverse_response,
    isotonic_regression,
    perceived_progress,
    response_at,
)

__all__ = [
    "CALIBRATION_VERSION",
    "POWER_PROFILE_POINTS",
    "RAMP_HALF_WIDTH",
    "ease_in_out_profile",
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
