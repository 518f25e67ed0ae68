"""The settings of a comparison (`CompareConfig`), checked once, with the choices of its rows and its scorecard."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from dpa_edge.checks import check_choice
from dpa_edge.evaluation import metrics
from dpa_edge.evaluation.protocol import timeline_waypoints
from dpa_edge.generation.methods import (
    COMPARE_METHODS,
    DEFAULT_GUIDANCE_SCALE,
    DEFAULT_MDPA,
    DIAGNOSTIC_METHODS,
    MDPAOptions,
    mdpa_options,
)
from dpa_edge.generation.sampler import DEFAULT_STITCHING
from dpa_edge.options import DTYPES
from dpa_guidance.energy import check_stitching

__all__ = ["DEFAULT_EXPONENTS", "FRAME_TIMES", "METHODS", "PACED_METHODS", "PACES", "CompareConfig", "check_exponents",
           "check_paces"]

METHODS = COMPARE_METHODS
"""The compared methods in the table's order (`COMPARE_METHODS`; `CompareConfig.methods`)."""
FRAME_TIMES = ("data", "reference")
PACES = {"fast": 1 / 3, "medium": 1 / 2, "slow": 2 / 3}
"""The paces of the scorecard: the crossing each requests (on the pace axis, module docstring)."""
PACED_METHODS = ("linear", "sigmoid", "sine", "calibrated", "mdpa", "mdpa-adam", "step")
"""The method families of the scorecard, in its order."""
DEFAULT_EXPONENTS = tuple(2.0 ** (e / 2) for e in range(-3, 4))
"""The exponent grid of the continuous knobs: 2^-1.5 .. 2^1.5 (0.35 .. 2.83), a factor sqrt(2) apart."""


def check_paces(names: Sequence[str]) -> tuple[str, ...]:
    """`names` if each is a pace of `PACES` (at least one, no repeats), else a ValueError listing them."""
    names = tuple(names)
    unknown = [n for n in names if n not in PACES]
    if unknown or not names or len(set(names)) != len(names):
        raise ValueError(f"unknown or repeated pace(s) {unknown or list(names)}; choose from: {', '.join(PACES)} "
                         f"(crossing at {', '.join(f'{v:.3g}' for v in PACES.values())})")
    return names


def check_exponents(exponents: Sequence[float]) -> tuple[float, ...]:
    """A grid of warp exponents, checked: at least 2 finite numbers > 0, increasing strictly."""
    grid = tuple(float(a) for a in exponents)
    if len(grid) < 2 or not all(math.isfinite(a) and a > 0 for a in grid) or any(b <= a for a, b in
                                                                                zip(grid, grid[1:])):
        raise ValueError(f"the pace grid must be at least 2 exponents > 0, increasing strictly, got {list(grid)}")
    return grid


@dataclass(frozen=True)
class CompareConfig:
    """Settings of `compare`; ``asdict`` of it goes into the JSON's ``config``.

    Args:
        num_clips: N, windows after slicing per method (and GT clips per draw).
        seed: the first sequence seed (sequence i uses seed + i); also seeds the GT draws.
        num_segments: K segments per long sequence.
        source: the source class (default ``"everyday"`` if the model has it, else its first class).
        targets: target classes (default every other class).
        guidance_scale: the CFG weight of every method (EDGE's 2).
        mdpa: M-DPA's knobs (`MDPAOptions`; a mapping of them is converted, `mdpa_options`), for both solvers
            (the Adam solver ignores trust_region); the JSON's ``mdpa`` holds its set knobs (`MDPAOptions.as_dict`).
        num_inference_steps, eta: EDGE's DDIM (50 steps, eta 1).
        frame_time: ``"data"`` (1/fps of the data) or ``"reference"`` (1/60, the references').
        feature_set: ``"aist"`` (the references') or ``"paper"`` (the reconstruction).
        diversity_pairs: ``None`` for all pairs (Bailando), else the number of sampled pairs.
        batch_size: sequences per ``sample()`` call; max_batch_size: segments per model call (None: the default
            for the model's device, `dpa_edge.generation.sampler.default_max_batch_size`).
        gt_block: consecutive data windows per block of the disjoint GT halves.
        monotone_tolerance: largest drop of the mean target-probability curve still counted as monotone.
        methods: the methods to run (a subset of `METHODS` + `DIAGNOSTIC_METHODS`).
        hold_target: the last ``hold_target`` segments are the target for every method. 1 (default) pins the last
            segment only, as the paper does; its first o frames are then the previous segment's mix (hard
            stitching copies tails into heads), so the target holds L - o frames while the source holds L. 2 makes
            the ends symmetric (the whole last window is the target); the schedules then run over the first K - 1
            segments. Not with the optional rows (`benchmarks/diagnostics/results/compare_held_target.md`).
        timeline: class names of the ``mdpa-timeline`` row (3 to K of them; None: no such row).
        timeline_segments: their waypoint segments (default evenly spaced, `timeline_waypoints`).
        continuation: add the ``mdpa-continuation`` row (held-out source clips continued).
        share_matched: also score every row against a GT draw with the class mix the classifier reads in its
            windows (``fid_k_matched``, ``fid_m_matched``; `share_matched_draw`).
        stitching: how every method's mixed predictions agree on the overlaps (`dpa_guidance.stitching`):
            ``"crossfade"`` (default, `DEFAULT_STITCHING`), ``"average"`` or ``"copy"`` (EDGE's, the paper's:
            segment k's tail overwrites k+1's head; `benchmarks/diagnostics/results/compare_average_stitching.md`).
        rotation_projection: project every x0 estimate's 6D rotations onto proper ones (default, as `dpa-motion`;
            `dpa_edge.model.representation.rotation_projection`); False: EDGE's sampler as it is.
        paces: the scorecard's paces (names of `dpa_edge.evaluation.scorecard.PACES`); None (default): no scorecard.
        pace_grid: the warp exponents the continuous knobs are tuned over (`scorecard.DEFAULT_EXPONENTS`).
        pace_tuning_sequences: tuning sequences per knob value (None: `scorecard.TUNING_PER_PAIR` per pair).
        paced_methods: the scorecard's families (a subset of `scorecard.PACED_METHODS`, all by default).
        compiled: generate with the model compiled (`dpa_edge.model.compile.compile_model`; outputs within float
            rounding).
        dtype: the model's arithmetic, ``"float32"`` or ``"bfloat16"`` (autocast, where the device computes it
            natively: `dpa_edge.model.compile.resolve_dtype`).
    """

    num_clips: int = 1000
    seed: int = 0
    num_segments: int = 5
    source: str | None = None
    targets: tuple[str, ...] | None = None
    guidance_scale: float = DEFAULT_GUIDANCE_SCALE
    mdpa: MDPAOptions = DEFAULT_MDPA
    num_inference_steps: int = 50
    eta: float = 1.0
    frame_time: str = "data"
    feature_set: str = "aist"
    diversity_pairs: int | None = None
    batch_size: int = 64
    max_batch_size: int | None = None
    gt_block: int = 6
    monotone_tolerance: float = 0.1
    methods: tuple[str, ...] = METHODS
    timeline: tuple[str, ...] | None = None
    timeline_segments: tuple[int, ...] | None = None
    continuation: bool = False
    hold_target: int = 1
    share_matched: bool = False
    stitching: str = DEFAULT_STITCHING
    rotation_projection: bool = True
    paces: tuple[str, ...] | None = None
    pace_grid: tuple[float, ...] = DEFAULT_EXPONENTS
    pace_tuning_sequences: int | None = None
    paced_methods: tuple[str, ...] = PACED_METHODS
    compiled: bool = False
    dtype: str = DTYPES[0]

    def __post_init__(self) -> None:
        for name in ("num_clips", "num_segments", "num_inference_steps", "batch_size", "gt_block"):
            if int(getattr(self, name)) < (2 if name in ("num_clips", "num_segments") else 1):
                raise ValueError(f"`{name}` is too small, got {getattr(self, name)}")
        if int(self.seed) < 0:  # numpy's generators take seeds >= 0 only
            raise ValueError(f"`seed` must be >= 0, got {self.seed}")
        check_stitching(self.stitching)
        check_choice("frame_time", self.frame_time, FRAME_TIMES)
        check_choice("feature_set", self.feature_set, metrics.FEATURE_SETS)
        check_choice("dtype", self.dtype, DTYPES)
        unknown = [m for m in self.methods if m not in METHODS + DIAGNOSTIC_METHODS]
        if unknown or not self.methods:
            raise ValueError(f"`methods` must be a non-empty subset of {METHODS + DIAGNOSTIC_METHODS}, "
                             f"got {list(self.methods)}")
        if not 1 <= int(self.hold_target) <= self.num_segments - 2:
            raise ValueError(f"`hold_target` must be 1 .. K - 2 = {self.num_segments - 2} (at least one segment "
                             f"between the source and the held target), got {self.hold_target}")
        if self.hold_target > 1 and (self.timeline is not None or self.continuation):
            raise ValueError("`hold_target` > 1 cannot be combined with the timeline or continuation rows")
        object.__setattr__(self, "mdpa", mdpa_options(self.mdpa))  # frozen: converted once, here
        if self.timeline is not None:
            timeline_waypoints(self.timeline, self.num_segments, self.timeline_segments)
        elif self.timeline_segments is not None:
            raise ValueError("`timeline_segments` needs `timeline` (the class names of the waypoints)")
        if self.paces is not None:
            object.__setattr__(self, "paces", check_paces(self.paces))
            object.__setattr__(self, "pace_grid", check_exponents(self.pace_grid))
            if self.hold_target > 1:
                raise ValueError("`paces` (the scorecard) cannot be combined with `hold_target` > 1")
            if self.pace_tuning_sequences is not None and int(self.pace_tuning_sequences) < 1:
                raise ValueError(f"`pace_tuning_sequences` must be >= 1, got {self.pace_tuning_sequences}")
            unknown = [m for m in self.paced_methods if m not in PACED_METHODS]
            if unknown or not self.paced_methods:
                raise ValueError(f"`paced_methods` must be a non-empty subset of {list(PACED_METHODS)}, got "
                                 f"{list(self.paced_methods)}")
