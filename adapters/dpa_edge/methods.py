"""The mixing methods: their names, display labels, the evaluation's M-DPA knobs, and the guider of each.

The one registry of methods for ``dpa-motion`` (`dpa_edge.cli`), the pipeline (`dpa_edge.pipeline`), the
evaluation (`dpa_edge.evaluate`), its report (`dpa_edge.report`), the viewer and the benchmarks: every guider
of a method name is built by `make_guidance`, so the CLI's methods are the evaluated ones.

- ``mdpa``: M-DPA with the exact solver; ``mdpa-adam``: the paper's 20 Adam steps (`MDPA_METHODS`).
- ``linear``, ``sigmoid``, ``sine``: fixed schedules (`SCHEDULE_METHODS`).
- ``step`` (`DIAGNOSTIC_METHODS`, evaluation only): switches to the target right after the source segment, the
  abrupt reference that per-window FID rewards (`benchmarks/diagnostics/fid_vs_source_share.py`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from dpa_edge.sampling import DEFAULT_STITCHING
from dpa_guidance import ControlEnergyGuidance, ScheduleGuidance

__all__ = [
    "ALL_METHODS",
    "COMPARE_METHODS",
    "DEFAULT_GUIDANCE_SCALE",
    "DEFAULT_MDPA",
    "DIAGNOSTIC_METHODS",
    "EXTRA_ROWS",
    "LABELS",
    "MDPA_METHODS",
    "MDPA_OPTIONAL_KNOBS",
    "METHODS",
    "METHOD_TITLES",
    "SCHEDULE_METHODS",
    "check_method",
    "make_guidance",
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
ALL_METHODS = METHODS + DIAGNOSTIC_METHODS
"""Every method `make_guidance` builds."""
COMPARE_METHODS = SCHEDULE_METHODS + MDPA_METHODS
"""The evaluation's default rows, in the table's order (the baselines first)."""
EXTRA_ROWS = ("mdpa-timeline", "mdpa-continuation")
"""The evaluation's optional rows (`CompareConfig.timeline`, `CompareConfig.continuation`): M-DPA, exact solver."""

METHOD_TITLES = {"mdpa": "M-DPA", "mdpa-adam": "M-DPA (Adam)", "linear": "Linear", "sigmoid": "Sigmoid",
                 "sine": "Sine"}  # fmt: skip
"""Short display names of `METHODS` (the demo's table, render panels, the viewer's headlines)."""
LABELS = {"ground_truth": "Ground Truth", "linear": "Linear", "sigmoid": "Sigmoid", "sine": "Sine",
          "step": "Step (hard switch)",
          "mdpa": "M-DPA (exact)", "mdpa-adam": "M-DPA (Adam, paper)",
          "mdpa-timeline": "M-DPA timeline", "mdpa-continuation": "M-DPA continuation"}
"""The evaluation's row labels (its table and figures), the Ground Truth and the optional rows included."""

DEFAULT_GUIDANCE_SCALE = 2.0
"""The CFG weight of every method (EDGE's 2)."""
DEFAULT_MDPA = {"lam": 10.0, "energy_weighting": "ddim", "trust_region": 0.2, "init": "ramp"}
"""M-DPA's knobs in the evaluation and `dpa-motion`: the validation sweep's choice under crossfade stitching
(`benchmarks/results/sweep_mdpa_crossfade.md`; the junction cost, swept at 1, 10 and 100, did not help FID: 0)."""
MDPA_OPTIONAL_KNOBS = ("energy_weight", "junction_weight", "prior_weight", "reference_schedule", "warm_start")
"""`ControlEnergyGuidance` options the evaluation's ``mdpa`` knobs may add to `DEFAULT_MDPA`'s."""


def check_method(method: str, choices: Sequence[str] = METHODS) -> str:
    """`method` if it is one of `choices` (default `METHODS`), else a ValueError listing them."""
    if method not in choices:
        raise ValueError(f"unknown method {method!r}; choose one of: {', '.join(choices)}")
    return method


def make_guidance(method: str, guidance_scale: float | str = DEFAULT_GUIDANCE_SCALE,
                  mdpa: Mapping[str, Any] | None = None, stitching: str = DEFAULT_STITCHING, *,
                  lam: float | None = None,
                  trust_region: float | None = None) -> ControlEnergyGuidance | ScheduleGuidance:
    """The guider of a method of `ALL_METHODS`, with the evaluation's M-DPA knobs unless overridden.

    Args:
        method: ``"mdpa"`` (exact solver), ``"mdpa-adam"`` (the paper's 20 Adam steps), ``"linear"``,
            ``"sigmoid"``, ``"sine"`` (heuristic schedules) or ``"step"`` (`DIAGNOSTIC_METHODS`).
        guidance_scale: the CFG weight (or ``"edge_ramp"``).
        mdpa: M-DPA's knobs (default `DEFAULT_MDPA`); the schedules take its lam and energy_weighting so that
            their recorded objective is the same J; the Adam solver ignores its trust_region.
        stitching: `dpa_guidance.stitching.STITCHINGS` (default `DEFAULT_STITCHING`; ``"copy"``: EDGE's), the same
            for every method.
        lam: the overlap-cost weight, replacing the knobs' (None keeps it).
        trust_region: the exact solver's radius around the ramp, replacing the knobs' (None keeps it; ``<= 0``:
            none).

    Returns:
        The guider.

    Raises:
        ValueError: an unknown method (listing `ALL_METHODS`).
    """
    check_method(method, ALL_METHODS)
    knobs = dict(DEFAULT_MDPA if mdpa is None else mdpa)
    if lam is not None:
        knobs["lam"] = lam
    if trust_region is not None:
        knobs["trust_region"] = trust_region if trust_region > 0 else None
    if method not in MDPA_METHODS:
        return ScheduleGuidance(method, guidance_scale=guidance_scale, lam=knobs.get("lam", 1.0),
                                energy_weighting=knobs.get("energy_weighting", DEFAULT_MDPA["energy_weighting"]),
                                stitching=stitching)
    if method == "mdpa-adam":
        knobs.pop("trust_region", None)
        return ControlEnergyGuidance(guidance_scale=guidance_scale, solver="adam", stitching=stitching, **knobs)
    return ControlEnergyGuidance(guidance_scale=guidance_scale, solver="exact", stitching=stitching, **knobs)
