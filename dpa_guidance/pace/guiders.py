"""The guiders at a pace: a calibrated schedule, and M-DPA with the calibrated weights as its prior."""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

import torch
from diffusers.configuration_utils import register_to_config

from dpa_guidance.guidance import ControlEnergyGuidance, ScheduleGuidance
from dpa_guidance.pace.profiles import DEFAULT_PROFILE, Profile
from dpa_guidance.pace.response import CalibratedSchedule
from dpa_guidance.schedules import (
    CALIBRATED_SCHEDULE,
)
from dpa_guidance.timeline import resolve_positions

__all__ = [
    "CalibratedControlEnergyGuidance",
    "CalibratedGuidance",
    "DEFAULT_PACE_PRIOR_WEIGHT",
    "PACE_INIT",
]

DEFAULT_PACE_PRIOR_WEIGHT = 2.5
"""`CalibratedControlEnergyGuidance`'s prior weight: about the median curvature of J per interior segment.

At this weight the prior and J pull about equally at the typical step: J dominates the first, noisiest steps, the
prior the last ones, where the content is settled and only the pace is left to keep (the check that chose it:
`docs/findings.md`, section 2)."""
PACE_INIT = "reference"
"""`CalibratedControlEnergyGuidance`'s initial weights: the calibrated weights of the requested profile."""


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
