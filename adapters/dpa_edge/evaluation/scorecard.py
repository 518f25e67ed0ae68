"""The scorecard at a chosen pace (``dpa-motion compare --paced``): every method family at the same pace, then scored.

Per-window FID against class-balanced data ranks methods by how early they leave the source: a faster transition
always wins it. The scorecard separates the two things a user chooses, how fast the motion changes domain (the
pace) and how real it is on the way (the realism):

- **The pace** (`pace_estimate`) is read by the fine instrument (the 10-frame classifier, trained separately from
  the 30-frame one that calibrated the model, `calibration`): its target-probability curve slid along
  each sequence, averaged over the sequences (every pair pooled). ``crossing`` is where that mean curve first
  reaches 1/2 (linearly interpolated), ``rise`` the span between its first crossings of 10 % and 90 % of its rise
  (`classifier.rise_length`), both on the *pace axis*: 0 at the centre of the source segment, 1 at the
  centre of the target segment, frames mapped linearly (`pace_axis`), the axis on which the schedules and the
  progress profiles place segment k at ``k / (K - 1)``. A hard switch at segment j (weights 0 before j, 1 from j)
  crosses at ``j / (K - 1)`` under copy stitching (segment j's head is segment j - 1's tail, so the target starts
  at j's own frames, from its centre on) and at ``(j - 1/2) / (K - 1)`` under crossfade (the two blend across
  their overlap, centred between the two segments). `crossing` is clipped to [0, 1]; ``crossing_frame`` is not.
- **Three paces** (`PACES`): ``fast``, ``medium``, ``slow`` cross at 1/3, 1/2, 2/3.
- **One knob per family** (`KNOBS`), chosen on tuning seeds (`TUNING_SEED_OFFSET`, disjoint from the scoring seeds):
  the schedules (linear, sigmoid, sine) run ``f(u^a)``, a time warp of their argument by an exponent a (ends kept, a
  > 1 later); ``calibrated`` runs the calibrated schedule of a ramp profile centred at c
  (`dpa_guidance.pace.ramp_profile`: it crosses 1/2 at ``u = c``, its slope fixed; why not the power profile
  ``u^a``: docs/findings.md, section 2); ``mdpa`` and ``mdpa-adam`` get the same requested profile as their pace
  (`dpa_guidance.pace.CalibratedControlEnergyGuidance`: a prior toward its calibrated weights, the solver started
  there, still solved exactly per step or with Adam); ``step`` its switching segment j = 1 .. K - 1. Each family
  runs every value of its grid (`DEFAULT_EXPONENTS`, `DEFAULT_CENTRES`, or the K - 1 segments) on the tuning
  sequences; the crossings, made monotone in the knob (isotonic regression), are inverted at the pace's crossing
  (linear in log a, or in c, between grid points; the nearest crossing for the step's segment; the grid's end where
  the pace lies beyond what the family reaches, flagged ``at_grid_edge``); then `REFINEMENTS` secant steps: the
  family runs at the chosen knob, the measurement joins the others, the knob is chosen again.
- **Realism at that pace**, on the scoring seeds (those of the Table 1 rows): ``fid_k`` / ``fid_m`` against
  held-out windows drawn with the row's own class mix (the share-matched draw of `protocol`, the class
  mix the 30-frame classifier reads in the row's windows), FlowMDM's ``pj`` and ``auj`` and the other seam scores,
  ``foot_sliding`` (`dpa_edge.evaluation.metrics.foot_sliding`: the foot joints' horizontal speed while in contact), the
  acceleration and jerk statistics; the class-balanced FIDs as ``fid_k_balanced`` / ``fid_m_balanced``.

`run_paced` returns the JSON's ``paced`` (``{pace: {method: scores}}``) and ``paced_config`` (the knobs chosen,
the tuning measurements, the instruments, the Ground Truth's own foot sliding and motion statistics). Its inputs are
checked before any generation (`check_paced_inputs` in `dpa_edge.evaluation.compare.compare`; on the command line
`paced_calibration`, the model folder's calibration), its options added by `add_paced_options`.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from dpa_edge.evaluation import metrics
from dpa_edge.evaluation.calibration import calibration_path, load_calibration
from dpa_edge.evaluation.classifier import MotionClassifier, window_positions
from dpa_edge.evaluation.config import (  # re-exported: the scorecard's choices
    DEFAULT_EXPONENTS,
    PACED_METHODS,
    PACES,
    CompareConfig,
    check_exponents,
    check_paces,
)
from dpa_edge.evaluation.curves import rise_length, sequence_probabilities
from dpa_edge.evaluation.generate import Generation, generate, process_state
from dpa_edge.evaluation.instruments import NO_FINE
from dpa_edge.evaluation.protocol import ground_truth_draws, transition_pairs
from dpa_edge.evaluation.scoring import record_clips, score_method, window_features
from dpa_edge.generation.methods import MDPA_METHODS, SCHEDULE_METHODS, make_guidance
from dpa_edge.model.representation import FPS
from dpa_guidance import ScheduleGuidance
from dpa_guidance.pace import DEFAULT_PACE_PRIOR_WEIGHT, RAMP_HALF_WIDTH, Calibration, isotonic_regression, ramp_profile
from dpa_guidance.schedules import get_schedule, knot_schedule

if TYPE_CHECKING:
    from dpa_edge.data.windows import WindowSet
    from dpa_edge.model.pretrained import PretrainedModel

__all__ = ["CONTRACT_KEYS", "DEFAULT_CENTRES", "DEFAULT_EXPONENTS", "KNOBS", "PACED_METHODS", "PACES", "PACE_LEVEL",
           "REFINEMENTS", "TUNING_PER_PAIR", "TUNING_SEED_OFFSET", "WarpedSchedule", "add_paced_options",
           "check_calibration_pairs", "check_exponents", "check_paced_inputs", "check_paces", "choose_knob",
           "family_guidance", "knob_grid", "knob_name", "pace_axis", "pace_estimate", "paced_calibration", "run_paced",
           "step_weights", "target_curves"]

CONTRACT_KEYS = ("crossing", "rise", "fid_k", "fid_m", "pj", "auj", "foot_sliding")
"""The keys every ``paced[pace][method]`` entry has (the JSON contract; more are allowed)."""
PACE_LEVEL = 0.5
"""The target probability whose first crossing is the pace."""
DEFAULT_CENTRES = tuple(0.2 + 0.075 * i for i in range(9))
"""The centre grid of the calibrated families' ramp profile: 0.2 .. 0.8, 9 points."""
REFINEMENTS = 1
"""Secant steps after the grid: the family is run at its chosen knob on the tuning sequences, the measurement joins
the grid's and the knob is chosen again (continuous knobs only)."""
TUNING_PER_PAIR = 4
"""Tuning sequences per transition pair by default (24 for the shipped model's 6 pairs)."""
TUNING_SEED_OFFSET = 1_000_000
"""Tuning sequence i has id (and seed offset) ``TUNING_SEED_OFFSET + i``: disjoint from the scoring sequences."""
_RAMP = f"centre c of the requested ramp profile tau(u) = clamp(1/2 + (u - c) / {2 * RAMP_HALF_WIDTH:g}, 0, 1)"
KNOBS = {
    **{m: "exponent a of the time warp u -> u^a of the weight schedule's argument" for m in SCHEDULE_METHODS},
    "calibrated": f"{_RAMP} (weights: the calibrated inverse response)",
    **{m: f"{_RAMP} (the prior's reference: its calibrated weights)" for m in MDPA_METHODS},
    "step": "switching segment j (weights 0 before j, 1 from j)",
}
"""What each family's one knob is."""


# ---------------------------------------------------------------------------------------------- the pace measure


def pace_axis(num_segments: int, segment_length: int, overlap: int) -> tuple[float, float]:
    """``(first, span)``: the pace axis u = (frame - first) / span, from the source segment's centre to the target's.

    Segment k holds frames ``k (L - o) .. k (L - o) + L - 1``, its centre ``k (L - o) + (L - 1) / 2``.
    """
    if int(num_segments) < 2 or not 0 <= int(overlap) < int(segment_length):
        raise ValueError(f"need K >= 2 segments and an overlap 0 <= o < L, got K={num_segments}, "
                         f"L={segment_length}, o={overlap}")
    hop = int(segment_length) - int(overlap)
    return (int(segment_length) - 1) / 2, float((int(num_segments) - 1) * hop)


def _first_crossing(curve: np.ndarray, centres: np.ndarray, level: float) -> float:
    """The frame where `curve` first reaches `level`, linearly interpolated between window centres; NaN if never."""
    above = np.flatnonzero(curve >= level)
    if len(above) == 0:
        return math.nan
    i = int(above[0])
    if i == 0:
        return float(centres[0])
    fraction = (level - curve[i - 1]) / (curve[i] - curve[i - 1])
    return float(centres[i - 1] + fraction * (centres[i] - centres[i - 1]))


def pace_estimate(curve: Sequence[float], centres: Sequence[float], num_segments: int, segment_length: int,
                  overlap: int, level: float = PACE_LEVEL) -> dict[str, float]:
    """The pace of a mean target-probability curve along K-segment sequences (module docstring).

    Args:
        curve: (W,) the mean target probability of the sliding windows.
        centres: (W,) the frame at each window's centre.
        num_segments: K.
        segment_length: L.
        overlap: o.
        level: the crossing level (default 1/2).

    Returns:
        ``{"crossing", "rise", "crossing_frame", "rise_frames"}``: the crossing on the pace axis (clipped to [0, 1];
        NaN if the curve never reaches `level`), the 10-90 % rise on it (NaN where the curve rises by less than
        `dpa_edge.evaluation.curves.MIN_RISE`), and both in frames.
    """
    curve, centres = np.asarray(curve, dtype=np.float64), np.asarray(centres, dtype=np.float64)
    if curve.ndim != 1 or curve.shape != centres.shape or len(curve) < 2:
        raise ValueError(f"need a (W,) curve and (W,) centres with W >= 2, got {curve.shape} and {centres.shape}")
    first, span = pace_axis(num_segments, segment_length, overlap)
    frame = _first_crossing(curve, centres, level)
    rise_frames = rise_length(curve, centres)
    crossing = min(1.0, max(0.0, (frame - first) / span)) if math.isfinite(frame) else math.nan
    return {"crossing": crossing, "rise": rise_frames / span, "crossing_frame": frame, "rise_frames": rise_frames}


def target_curves(positions: torch.Tensor, records: Sequence[dict],
                  classifier: MotionClassifier) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Each sequence's target probability along it, ``(curves (S, W), centres (W,))``, slid with the window."""
    probabilities, centres = sequence_probabilities(classifier, positions)
    targets = torch.tensor([classifier.class_index(r["pair"][1]) for r in records])
    return probabilities[torch.arange(len(records)), :, targets].numpy(), centres.numpy()


# ---------------------------------------------------------------------------------------------- the knobs


@dataclass(frozen=True)
class WarpedSchedule:
    """A named schedule with its argument warped: ``w(u) = f(u^a)`` (ends kept: f(0) = 0, f(1) = 1)."""

    name: str
    exponent: float

    def __post_init__(self) -> None:
        get_schedule(self.name)
        check_exponents((self.exponent, self.exponent + 1.0))

    def __call__(self, u: torch.Tensor) -> torch.Tensor:
        """Weights at segment positions u in [0, 1]."""
        return get_schedule(self.name)(u.clamp(0.0, 1.0) ** self.exponent)


def step_weights(segment: int, num_segments: int) -> tuple[float, ...]:
    """The hard switch at segment j: weights 0 for k < j, 1 for k >= j (j = 1 .. K - 1)."""
    if not 1 <= int(segment) <= int(num_segments) - 1:
        raise ValueError(f"a hard switch needs a segment 1 .. K - 1 = {int(num_segments) - 1}, got {segment}")
    return tuple(0.0 if k < int(segment) else 1.0 for k in range(int(num_segments)))


def knob_grid(method: str, num_segments: int, exponents: Sequence[float] = DEFAULT_EXPONENTS) -> list:
    """The values a family's knob is tuned over.

    The schedules' exponents, the calibrated families' ramp centres (`DEFAULT_CENTRES`), the step's segments 1 ..
    K - 1.
    """
    if method not in PACED_METHODS:
        raise ValueError(f"unknown paced method {method!r}; choose one of: {', '.join(PACED_METHODS)}")
    if method == "step":
        return list(range(1, int(num_segments)))
    return list(check_exponents(exponents)) if method in SCHEDULE_METHODS else list(DEFAULT_CENTRES)


def knob_name(method: str) -> str:
    """What a family's knob is called in the JSON: ``"exponent"``, ``"centre"`` or ``"segment"``."""
    return "segment" if method == "step" else "exponent" if method in SCHEDULE_METHODS else "centre"


def family_guidance(method: str, knob: float, pair: tuple[str, str], config: CompareConfig,
                    calibration: Calibration | None = None) -> Any:
    """The guider of a family at a knob value for one pair, with the comparison's scale, knobs and stitching.

    Raises:
        ValueError: an unknown family, or a calibrated family (calibrated, mdpa, mdpa-adam) without a calibration.
    """
    common = dict(guidance_scale=config.guidance_scale, lam=config.mdpa.lam,
                  energy_weighting=config.mdpa.energy_weighting, stitching=config.stitching)
    if method in SCHEDULE_METHODS:
        return ScheduleGuidance(WarpedSchedule(method, float(knob)), **common)
    if method == "step":
        return ScheduleGuidance(knot_schedule(step_weights(int(knob), config.num_segments)), **common)
    if method not in PACED_METHODS:
        raise ValueError(f"unknown paced method {method!r}; choose one of: {', '.join(PACED_METHODS)}")
    if calibration is None:
        raise ValueError(f"the paced {method!r} row needs the model's calibration (dpa-motion calibrate)")
    pace = calibration.schedule(pair[0], pair[1], ramp_profile(float(knob)))
    return make_guidance(method, config.guidance_scale, config.mdpa, config.stitching, pace=pace)


def check_calibration_pairs(calibration: Calibration, pairs: Sequence[tuple[str, str]], origin: str) -> None:
    """Refuse a calibration that cannot pace every compared pair, naming `origin` (its file) and the pairs."""
    problems = []
    for source, target in pairs:
        try:
            calibration.schedule(source, target)
        except ValueError as error:
            problems.append(str(error))
    if problems:
        raise ValueError(f"{origin} cannot pace the compared pairs: {' '.join(problems)} Calibrate the model for "
                         "them (dpa-motion calibrate --model DIR --classes ...) or leave them out (--source, --target)")


def choose_knob(method: str, knobs: Sequence[float], crossings: Sequence[float], target: float) -> dict:
    """The knob whose crossing meets `target`, from the tuning measurements (module docstring).

    Args:
        method: the family (``"step"``: the nearest crossing; else interpolated: in log a for the exponents,
            linearly for the centres).
        knobs: the knob values, increasing (a later crossing for a larger knob).
        crossings: the measured crossing at each knob (NaN: never reached 1/2, read as 1).
        target: the pace's crossing.

    Returns:
        ``{"value", "expected_crossing", "at_grid_edge"}``.
    """
    x = np.asarray(knobs, dtype=np.float64)
    y = np.asarray([1.0 if not math.isfinite(c) else c for c in crossings], dtype=np.float64)
    if len(x) != len(y) or len(x) < 1:
        raise ValueError(f"need one crossing per knob, got {len(y)} for {len(x)}")
    if method == "step":
        i = int(np.argmin(np.abs(y - target)))
        return {"value": int(x[i]), "expected_crossing": float(y[i]), "at_grid_edge": bool(
            (i == 0 and target < y[i]) or (i == len(x) - 1 and target > y[i]))}
    fit = isotonic_regression(y).numpy()
    axis = np.log(x) if knob_name(method) == "exponent" else x  # interpolated in log a, or in c
    if target <= fit[0] or target >= fit[-1]:
        i = 0 if target <= fit[0] else len(x) - 1
        return {"value": float(x[i]), "expected_crossing": float(fit[i]), "at_grid_edge": True}
    i = int(np.flatnonzero(fit >= target)[0])  # fit[i - 1] < target <= fit[i]
    fraction = (target - fit[i - 1]) / (fit[i] - fit[i - 1])
    value = axis[i - 1] + fraction * (axis[i] - axis[i - 1])
    return {"value": float(np.exp(value) if knob_name(method) == "exponent" else value),
            "expected_crossing": float(target), "at_grid_edge": False}


# ---------------------------------------------------------------------------------------------- the run


def _pace_of(records: list[dict], context: PacedContext) -> dict:
    """The pace of a set of sequences: `pace_estimate` of the fine instrument's mean curve."""
    positions = record_clips(records, context.normalizer, context.length, None)[0]
    curves, centres = target_curves(positions, records, context.fine_classifier)
    config = context.setup.config
    return pace_estimate(curves.mean(axis=0), centres, config.num_segments, context.length, context.length // 2)


@dataclass(frozen=True)
class PacedContext:
    """What the scorecard shares with the comparison: the generation setup, the instruments, the GT and the jobs."""

    setup: Generation
    normalizer: Any
    classifier: MotionClassifier
    fine_classifier: MotionClassifier
    gt_windows: WindowSet
    gt: dict
    cover: list[str]
    jobs: list[tuple[int, tuple[str, str]]]
    length: int
    calibration: Calibration


def _tuning_jobs(context: PacedContext) -> list[tuple[int, tuple[str, str]]]:
    """The tuning sequences: ids from `TUNING_SEED_OFFSET`, cycling over the pairs as the scoring ones do."""
    config = context.setup.config
    pairs = list(dict.fromkeys(p for _, p in context.jobs))
    count = config.pace_tuning_sequences or TUNING_PER_PAIR * len(pairs)
    return [(TUNING_SEED_OFFSET + i, pairs[i % len(pairs)]) for i in range(count)]


def _tune(context: PacedContext, method: str, jobs: list[tuple[int, tuple[str, str]]],
          knobs: Sequence[float] | None = None) -> dict:
    """Run a family at each knob (default: its grid) on the tuning jobs: ``{"knobs", "crossings", "rises"}``."""
    config, calibration = context.setup.config, context.calibration
    knobs = knob_grid(method, config.num_segments, config.pace_grid) if knobs is None else list(knobs)
    crossings, rises = [], []
    for knob in knobs:
        records = generate(context.setup, method, jobs,
                           guidance_of=lambda pair, k=knob: family_guidance(method, k, pair, config, calibration))
        pace = _pace_of(records, context)
        crossings.append(pace["crossing"])
        rises.append(pace["rise"])
    return {"knobs": knobs, "crossings": crossings, "rises": rises}


def _merged(measured: dict, more: dict) -> dict:
    """Two sets of tuning measurements as one, sorted by knob (a repeated knob keeps its first measurement)."""
    rows = {}
    for part in (measured, more):
        for k, c, r in zip(part["knobs"], part["crossings"], part["rises"]):
            rows.setdefault(float(k), (c, r))
    knobs = sorted(rows)
    return {"knobs": knobs, "crossings": [rows[k][0] for k in knobs], "rises": [rows[k][1] for k in knobs]}


def _refine(context: PacedContext, method: str, jobs: list[tuple[int, tuple[str, str]]], measured: dict,
            target: float) -> tuple[dict, dict]:
    """`REFINEMENTS` secant steps toward `target` for a continuous knob: ``(chosen, measurements)``."""
    chosen = choose_knob(method, measured["knobs"], measured["crossings"], target)
    for _ in range(REFINEMENTS if method != "step" else 0):
        if chosen["at_grid_edge"]:
            break
        measured = _merged(measured, _tune(context, method, jobs, [chosen["value"]]))
        chosen = choose_knob(method, measured["knobs"], measured["crossings"], target)
    return chosen, measured


def _ground_truth_reference(context: PacedContext) -> dict:
    """The Ground Truth row's windows (the second draw) measured as the paced rows are: foot sliding and motion."""
    config = context.setup.config
    _, second, _ = ground_truth_draws(context.gt_windows.labels.numpy(), context.gt_windows.classes, context.cover,
                                      config.num_clips, seed=config.seed, block=config.gt_block)
    positions = window_positions(context.gt_windows).numpy()[second]
    row = context.gt["row"]
    keys = ("fid_k", "fid_m", "accel_mean", "accel_var", "jerk_mean", "jerk_var", "pj", "auj")
    return {**{k: row[k] for k in keys if k in row}, **metrics.foot_sliding(positions, FPS)}


_KEPT = ("seam_percentile", "seam_percentile_median", "seam_accel_ratio", "accel_mean", "accel_var", "jerk_mean",
         "jerk_var", "energy_total", "num_generated", "num_gt", "clip_classes", "matched_draw")
"""The scores of `score_method` every paced entry keeps besides the contract's."""


def _score(context: PacedContext, method: str, knob: float, pace: str, tuned: dict) -> dict:
    """One paced entry: the family at its chosen knob on the scoring sequences, scored (main process)."""
    config, calibration = context.setup.config, context.calibration
    records = generate(context.setup, method, context.jobs,
                       guidance_of=lambda pair: family_guidance(method, knob, pair, config, calibration))
    if not process_state().is_main_process:
        return {}
    matched = replace(config, share_matched=True)
    scores = score_method(records, context.normalizer, context.classifier, context.gt, matched, context.length,
                          context.fine_classifier)
    fine = scores["fine"]
    measured = pace_estimate(fine["curve"], fine["curve_centres"], config.num_segments, context.length,
                             context.length // 2)
    clips = record_clips(records, context.normalizer, context.length, config.num_clips)[1]
    target = PACES[pace]
    return {
        "crossing": measured["crossing"], "rise": measured["rise"],
        "fid_k": scores["fid_k_matched"], "fid_m": scores["fid_m_matched"],
        "pj": scores["pj"], "auj": scores["auj"], **metrics.foot_sliding(clips.numpy(), FPS),
        "knob": {"name": knob_name(method), "value": knob, **tuned},
        "target_crossing": target, "crossing_error": measured["crossing"] - target,
        "crossing_frame": measured["crossing_frame"], "rise_frames": measured["rise_frames"],
        "fid_k_balanced": scores["fid_k"], "fid_m_balanced": scores["fid_m"],
        "fine_target_prob_end": fine["target_prob_end"], "curve": fine["curve"],
        **{k: scores[k] for k in _KEPT},
    }


def run_paced(context: PacedContext, paces: Sequence[str], say=None) -> tuple[dict, dict]:
    """The scorecard: tune every family's knob on the tuning seeds, then score each pace on the scoring seeds.

    Args:
        context: the comparison's setup (`PacedContext`); its config's ``pace_grid`` and ``pace_tuning_sequences``.
        paces: names of `PACES` (checked).
        say: prints progress (None: silent).

    Returns:
        ``(paced, paced_config)``: ``{pace: {method: entry}}`` (empty entries on processes other than the main
        one) and the record of how it was made.
    """
    say = say or (lambda _: None)
    paces = check_paces(paces)
    config = context.setup.config
    if context.gt.get("all_features") is None:
        context = replace(context, gt={**context.gt, "all_features": window_features(context.gt_windows, config)})
    jobs = _tuning_jobs(context)
    tuning, seconds = {}, {}
    for method in config.paced_methods:
        start = time.perf_counter()
        tuning[method] = _tune(context, method, jobs)
        seconds[f"tune {method}"] = time.perf_counter() - start
        say(f"paced: {method} tuned in {seconds[f'tune {method}']:.0f} s: crossings "
            + ", ".join(f"{k:.3g}: {c:.3f}" for k, c in zip(tuning[method]["knobs"], tuning[method]["crossings"])))
    chosen: dict[str, dict[str, dict]] = {pace: {} for pace in paces}
    refined: dict[str, dict[str, dict]] = {pace: {} for pace in paces}
    for method in config.paced_methods:
        start = time.perf_counter()
        for pace in paces:
            chosen[pace][method], refined[pace][method] = _refine(context, method, jobs, tuning[method], PACES[pace])
        seconds[f"refine {method}"] = time.perf_counter() - start
        say(f"paced: {method} refined in {seconds[f'refine {method}']:.0f} s: knobs "
            + ", ".join(f"{p} {chosen[p][method]['value']:.3g}" for p in paces))
    paced: dict[str, dict[str, dict]] = {}
    for pace in paces:
        paced[pace] = {}
        for method in config.paced_methods:
            start = time.perf_counter()
            knob = chosen[pace][method]
            entry = _score(context, method, knob["value"], pace, {k: v for k, v in knob.items() if k != "value"})
            paced[pace][method] = entry
            seconds[f"{pace} {method}"] = time.perf_counter() - start
        say(f"paced: {pace} scored: crossings " + ", ".join(
            f"{m} {e.get('crossing', math.nan):.3f}" for m, e in paced[pace].items()))
    ids = [i for i, _ in jobs]
    described = {
        "paces": {p: PACES[p] for p in paces}, "methods": list(config.paced_methods), "level": PACE_LEVEL,
        "axis": "0 = the centre of the source segment, 1 = the centre of the target segment (frames linear); "
                "crossing: the pooled mean fine-instrument curve's first crossing of 1/2, rise: its 10-90 % rise",
        "knobs": KNOBS, "pace_grid": list(config.pace_grid), "centre_grid": list(DEFAULT_CENTRES),
        "ramp_half_width": RAMP_HALF_WIDTH, "refinements": REFINEMENTS, "tuning": tuning, "refined": refined,
        "tuning_sequence_ids": [ids[0], ids[-1]], "tuning_sequences": len(jobs),
        "scoring_sequence_ids": [context.jobs[0][0], context.jobs[-1][0]],
        "chosen": {p: {m: c["value"] for m, c in v.items()} for p, v in chosen.items()},
        "prior_weight": DEFAULT_PACE_PRIOR_WEIGHT if config.mdpa.prior_weight is None else config.mdpa.prior_weight,
        "pace_instrument": {"role": "scores the pace (held out: not the calibration's instrument)",
                            "window_frames": int(context.fine_classifier.config.window)},
        "calibration_instrument": dict(context.calibration.metadata.get("instrument", {})),
        "calibration_sampler": dict(context.calibration.metadata.get("sampler", {})),
        "fid": "share-matched: held-out windows drawn with the class mix the 30-frame classifier reads in the row's "
               "windows (fid_k, fid_m); class-balanced as fid_k_balanced, fid_m_balanced",
        "foot_sliding": f"m/s, horizontal speed of the ankles and toes while within {metrics.FOOT_CONTACT_HEIGHT} m "
                        "of their clip's lowest point, on the FID's windows",
        "ground_truth": _ground_truth_reference(context) if process_state().is_main_process else {},
        "seconds": seconds,
    }
    return paced, described



# ------------------------------------------------------------------- the scorecard's inputs (`compare`, its CLI)


def check_paced_inputs(fine_classifier: MotionClassifier | None, calibration: Calibration | None,
                       pairs: Sequence[tuple[str, str]]) -> None:
    """Refuse `compare.compare`'s ``paces`` without the fine instrument or a calibration of every pair."""
    if fine_classifier is None:
        raise ValueError("the scorecard at a pace (`paces`) reads the pace with the fine instrument: give "
                         "`fine_classifier`")
    if calibration is None:
        raise ValueError("the scorecard at a pace (`paces`) needs the model's calibration (dpa-motion calibrate "
                         "--model DIR): give `calibration`")
    check_calibration_pairs(calibration, pairs, "the calibration")


def paced_calibration(args: argparse.Namespace, config: CompareConfig, loaded: PretrainedModel) -> Calibration:
    """The model folder's calibration for ``--paced``, checked before any data is read or classifier trained.

    Raises:
        ValueError: ``--fine-classifier none`` (the pace's instrument), compared pairs the file cannot pace.
        FileNotFoundError: the folder has no calibration (the message says how to make one).
    """
    if args.fine_classifier is not None and str(args.fine_classifier).lower() == NO_FINE:
        raise ValueError(f"--paced reads the pace with the fine instrument: leave out --fine-classifier {NO_FINE}")
    calibration = load_calibration(loaded)
    try:
        pairs = transition_pairs(loaded.classes, config.source, config.targets)
    except ValueError as error:
        raise ValueError(f"--source / --target: {error} (the model in {loaded.directory})") from None
    check_calibration_pairs(calibration, pairs, str(calibration_path(loaded.directory)))
    return calibration


def add_paced_options(parser: argparse.ArgumentParser) -> None:
    """`dpa-motion compare`'s scorecard options: ``--paced``, ``--pace-tuning-sequences``, ``--pace-grid``."""
    paced = parser.add_argument_group(
        "the scorecard at a chosen pace", "every method family set to each pace by its own knob (chosen on tuning "
        "seeds), scored on the rows' seeds with share-matched FIDs, seams and foot sliding (the JSON's \"paced\"); "
        "needs the model folder's calibration.json (dpa-motion calibrate) and the fine instrument")
    paced.add_argument("--paced", nargs="?", const=",".join(PACES), type=_paces_arg, metavar="PACE,PACE,...",
                       help=f"run the scorecard at these paces (default, when given without a value: all of "
                            f"{', '.join(f'{n} = crossing at {v:.3g}' for n, v in PACES.items())})")
    paced.add_argument("--pace-tuning-sequences", type=int, metavar="N",
                       help=f"tuning sequences per knob value (default {TUNING_PER_PAIR} per transition pair; their "
                            "seeds are disjoint from the scored ones)")
    paced.add_argument("--pace-grid", type=_exponents_arg, default=DEFAULT_EXPONENTS, metavar="A,A,...",
                       help="the warp exponents the continuous knobs are tuned over (default 0.35 .. 2.83, a factor "
                            "sqrt(2) apart)")


def _paces_arg(text: str) -> tuple[str, ...]:
    """A ``--paced`` argument: comma-separated names of `PACES` (an argparse error listing them otherwise)."""
    try:
        return check_paces([name.strip() for name in text.split(",") if name.strip()])
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _exponents_arg(text: str) -> tuple[float, ...]:
    """A ``--pace-grid`` argument: comma-separated exponents > 0, increasing."""
    try:
        return check_exponents([float(v) for v in text.split(",")])
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
