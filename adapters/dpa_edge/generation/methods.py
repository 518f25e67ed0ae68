"""The mixing methods: their names, display labels, the evaluation's M-DPA knobs, and the guider of each.

The one registry of methods for ``dpa-motion`` (`dpa_edge.cli`), the pipeline (`dpa_edge.pipeline`), the
evaluation (`dpa_edge.evaluation`), its report, the viewer and the benchmarks: every guider
of a method name is built by `make_guidance`, so the CLI's methods are the evaluated ones.

- ``mdpa``: M-DPA with the exact solver; ``mdpa-adam``: the paper's 20 Adam steps (`MDPA_METHODS`).
- ``linear``, ``sigmoid``, ``sine``: fixed schedules (`SCHEDULE_METHODS`).
- ``step`` (`DIAGNOSTIC_METHODS`, evaluation only): switches to the target right after the source segment, the
  abrupt reference that per-window FID rewards (`benchmarks/diagnostics/fid_vs_source_share.py`).
- ``calibrated`` (`PACE_METHODS`, ``dpa-motion transition``): the schedule of a requested pace, the inverse of the
  model's calibrated response (`dpa_guidance.pace`); `make_guidance` takes it as ``pace``
  (`dpa_edge.evaluation.calibration.calibrated_pace`).
- M-DPA at a pace: ``make_guidance("mdpa", pace=...)`` (or ``"mdpa-adam"``) is
  `dpa_guidance.pace.CalibratedControlEnergyGuidance`: the same objective, solver and knobs plus a prior toward the
  calibrated weights of the pace (``prior_weight``, default `dpa_guidance.pace.DEFAULT_PACE_PRIOR_WEIGHT`), the
  solver started there (its trust region centred on them). Without ``pace``, ``mdpa`` is the paper's objective.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

from dpa_edge.generation.sampler import DEFAULT_STITCHING
from dpa_guidance import ControlEnergyGuidance, ScheduleGuidance
from dpa_guidance.pace import (
    DEFAULT_PACE_PRIOR_WEIGHT,
    CalibratedControlEnergyGuidance,
    CalibratedGuidance,
    CalibratedSchedule,
)

__all__ = [
    "ALL_METHODS",
    "COMPARE_METHODS",
    "DEFAULT_GUIDANCE_SCALE",
    "DEFAULT_MDPA",
    "DIAGNOSTIC_METHODS",
    "EXTRA_ROWS",
    "LABELS",
    "MDPA_KNOBS",
    "MDPA_METHODS",
    "MDPA_OPTIONAL_KNOBS",
    "METHODS",
    "METHOD_TITLES",
    "PACE_METHODS",
    "SCHEDULE_METHODS",
    "MDPAOptions",
    "check_method",
    "make_guidance",
    "mdpa_options",
]

MDPA_METHODS = ("mdpa", "mdpa-adam")
"""M-DPA with the exact solver (the default) and with the paper's Adam solver."""
SCHEDULE_METHODS = ("linear", "sigmoid", "sine")
"""The heuristic schedules."""
METHODS = MDPA_METHODS + SCHEDULE_METHODS
"""The methods of ``dpa-motion`` and the pipeline, M-DPA first."""
DIAGNOSTIC_METHODS = ("step",)
"""Rows run only on request: ``step`` switches to the target right after the source segment (the abrupt
reference that per-window FID rewards; `benchmarks/diagnostics/fid_vs_source_share.py`)."""
PACE_METHODS = ("calibrated",)
"""Schedules at a requested pace: ``calibrated`` needs the model folder's calibration (`evaluation.calibration`)."""
ALL_METHODS = METHODS + DIAGNOSTIC_METHODS + PACE_METHODS
"""Every method `make_guidance` builds."""
COMPARE_METHODS = SCHEDULE_METHODS + MDPA_METHODS
"""The evaluation's default rows, in the table's order (the baselines first)."""
EXTRA_ROWS = ("mdpa-timeline", "mdpa-continuation")
"""The evaluation's optional rows (`CompareConfig.timeline`, `CompareConfig.continuation`): M-DPA, exact solver."""

METHOD_TITLES = {"mdpa": "M-DPA", "mdpa-adam": "M-DPA (Adam)", "linear": "Linear", "sigmoid": "Sigmoid",
                 "sine": "Sine"}  # fmt: skip
"""Short display names of `METHODS` (the demo's table, render panels, the viewer's headlines)."""
LABELS = {"ground_truth": "Ground Truth", "linear": "Linear", "sigmoid": "Sigmoid", "sine": "Sine",
          "step": "Step (hard switch)", "calibrated": "Calibrated",
          "mdpa": "M-DPA (exact)", "mdpa-adam": "M-DPA (Adam, paper)",
          "mdpa-timeline": "M-DPA timeline", "mdpa-continuation": "M-DPA continuation"}
"""The evaluation's row labels (its table and figures), the Ground Truth and the optional rows included."""

DEFAULT_GUIDANCE_SCALE = 2.0
"""The CFG weight of every method (EDGE's 2)."""
MDPA_KNOBS = ("lam", "energy_weighting", "trust_region", "init")
"""The knobs every M-DPA setting of the evaluation states (`MDPAOptions`; written to its JSON even when None)."""
MDPA_OPTIONAL_KNOBS = ("energy_weight", "junction_weight", "prior_weight", "reference_schedule", "warm_start")
"""`ControlEnergyGuidance` options an `MDPAOptions` may add (None: `ControlEnergyGuidance`'s default, not written)."""


@dataclass(frozen=True)
class MDPAOptions:
    """M-DPA's knobs in the evaluation and `dpa-motion`, passed to `ControlEnergyGuidance` (docs/method.md).

    The defaults (`DEFAULT_MDPA`) are the validation sweep's choice under crossfade stitching
    (`benchmarks/results/sweep_mdpa_crossfade.md`; the junction cost, swept at 1, 10 and 100, did not help FID).

    Attributes:
        lam: weight of the overlap cost (also the schedules' recorded objective).
        energy_weighting: ``c_t`` of the control energy (also the schedules').
        trust_region: the exact solver's radius around the ramp; None: the whole box (the Adam solver ignores it).
        init: the solver's initial weights (``"ramp"`` or ``"constant"``).
        energy_weight, junction_weight, prior_weight, reference_schedule, warm_start: the advanced knobs
            (`MDPA_OPTIONAL_KNOBS`); None leaves `ControlEnergyGuidance`'s default.
    """

    lam: float = 10.0
    energy_weighting: str = "ddim"
    trust_region: float | None = 0.2
    init: str = "ramp"
    energy_weight: float | None = None
    junction_weight: float | None = None
    prior_weight: float | None = None
    reference_schedule: str | None = None
    warm_start: bool | None = None

    @classmethod
    def from_mapping(cls, knobs: Mapping[str, Any]) -> MDPAOptions:
        """The options of a ``{knob: value}`` mapping (a benchmark's, the CLI's); unnamed knobs keep the defaults.

        Raises:
            TypeError: `knobs` is not a mapping.
            ValueError: a key that is not a knob (naming the valid ones).
        """
        if not isinstance(knobs, Mapping):
            raise TypeError(f"`mdpa` must be an MDPAOptions or a mapping of its knobs, got {type(knobs).__name__}")
        unknown = sorted(set(knobs) - set(MDPA_KNOBS) - set(MDPA_OPTIONAL_KNOBS))
        if unknown:
            raise ValueError(f"`mdpa` takes {sorted(MDPA_KNOBS)} (+ {', '.join(MDPA_OPTIONAL_KNOBS)}), got {unknown}")
        return cls(**knobs)

    def as_dict(self) -> dict[str, Any]:
        """The set knobs: the four of `MDPA_KNOBS` always, an optional one only when not None (the JSON's ``mdpa``)."""
        return {f.name: getattr(self, f.name) for f in fields(self)
                if f.name in MDPA_KNOBS or getattr(self, f.name) is not None}


DEFAULT_MDPA = MDPAOptions()
"""M-DPA's knobs in the evaluation and `dpa-motion` (`MDPAOptions`' defaults)."""


def mdpa_options(mdpa: MDPAOptions | Mapping[str, Any] | None) -> MDPAOptions:
    """`mdpa` as `MDPAOptions`: itself, `DEFAULT_MDPA` for None, or `MDPAOptions.from_mapping` of a mapping."""
    if mdpa is None:
        return DEFAULT_MDPA
    return mdpa if isinstance(mdpa, MDPAOptions) else MDPAOptions.from_mapping(mdpa)


def check_method(method: str, choices: Sequence[str] = METHODS) -> str:
    """`method` if it is one of `choices` (default `METHODS`), else a ValueError listing them."""
    if method not in choices:
        raise ValueError(f"unknown method {method!r}; choose one of: {', '.join(choices)}")
    return method


def make_guidance(method: str, guidance_scale: float | str = DEFAULT_GUIDANCE_SCALE,
                  mdpa: MDPAOptions | Mapping[str, Any] | None = None,
                  stitching: str = DEFAULT_STITCHING, *,
                  lam: float | None = None,
                  trust_region: float | None = None,
                  pace: CalibratedSchedule | None = None) -> ControlEnergyGuidance | ScheduleGuidance:
    """The guider of a method of `ALL_METHODS`, with the evaluation's M-DPA knobs unless overridden.

    Args:
        method: ``"mdpa"`` (exact solver), ``"mdpa-adam"`` (the paper's 20 Adam steps), ``"linear"``,
            ``"sigmoid"``, ``"sine"`` (heuristic schedules) or ``"step"`` (`DIAGNOSTIC_METHODS`).
        guidance_scale: the CFG weight (or ``"edge_ramp"``).
        mdpa: M-DPA's knobs (`MDPAOptions`, or a mapping of them, `mdpa_options`; default `DEFAULT_MDPA`); the
            schedules take its lam and energy_weighting so that their recorded objective is the same J; the Adam
            solver ignores its trust_region.
        stitching: `dpa_guidance.stitching.STITCHINGS` (default `DEFAULT_STITCHING`; ``"copy"``: EDGE's), the same
            for every method.
        lam: the overlap-cost weight, replacing the knobs' (None keeps it).
        trust_region: the exact solver's radius around the ramp, replacing the knobs' (None keeps it; ``<= 0``:
            none).
        pace: the pair's calibrated schedule of a requested profile (`dpa_edge.evaluation.calibration.calibrated_pace`):
            required for ``"calibrated"``; for ``"mdpa"`` / ``"mdpa-adam"`` it gives M-DPA at that pace
            (`dpa_guidance.pace.CalibratedControlEnergyGuidance`: the knobs' prior_weight, default
            `DEFAULT_PACE_PRIOR_WEIGHT`, toward the calibrated weights, the solver started at them); refused for the
            other methods.

    Returns:
        The guider.

    Raises:
        ValueError: an unknown method (listing `ALL_METHODS`), an unknown knob in `mdpa` (listing them), a pace for
            a method that takes none, or a pace with a named ``reference_schedule`` in the knobs.
    """
    check_method(method, ALL_METHODS)
    options = mdpa_options(mdpa)
    if lam is not None:
        options = replace(options, lam=lam)
    if trust_region is not None:
        options = replace(options, trust_region=trust_region if trust_region > 0 else None)
    if method in PACE_METHODS:
        if pace is None:
            raise ValueError(f"method {method!r} needs `pace`, the pair's calibrated schedule "
                             "(dpa_edge.evaluation.calibration.calibrated_pace)")
        return CalibratedGuidance.from_schedule(pace, guidance_scale=guidance_scale, lam=options.lam,
                                                energy_weighting=options.energy_weighting, stitching=stitching)
    if pace is not None and method not in MDPA_METHODS:
        raise ValueError(f"method {method!r} takes no `pace`: it is for calibrated, {', '.join(MDPA_METHODS)}")
    if method not in MDPA_METHODS:
        return ScheduleGuidance(method, guidance_scale=guidance_scale, lam=options.lam,
                                energy_weighting=options.energy_weighting, stitching=stitching)
    knobs = options.as_dict()
    if pace is not None:
        if options.reference_schedule is not None:
            raise ValueError(f"M-DPA at a pace pulls toward the pace's calibrated weights; the knobs' "
                             f"reference_schedule {options.reference_schedule!r} would replace them: leave it unset")
        knobs.pop("init")  # the solver starts at the calibrated weights (PACE_INIT)
        knobs["prior_weight"] = DEFAULT_PACE_PRIOR_WEIGHT if options.prior_weight is None else options.prior_weight
        if method == "mdpa-adam":
            knobs.pop("trust_region")
        solver = "adam" if method == "mdpa-adam" else "exact"
        return CalibratedControlEnergyGuidance.from_schedule(pace, guidance_scale=guidance_scale, solver=solver,
                                                             stitching=stitching, **knobs)
    if method == "mdpa-adam":
        knobs.pop("trust_region")
        return ControlEnergyGuidance(guidance_scale=guidance_scale, solver="adam", stitching=stitching, **knobs)
    return ControlEnergyGuidance(guidance_scale=guidance_scale, solver="exact", stitching=stitching, **knobs)
