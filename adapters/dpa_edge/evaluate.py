"""The paper's evaluation (section 5.3, Table 1, section 6) and what it does not measure.

`compare` runs Ground Truth, Linear, Sigmoid, Sine, M-DPA (exact, the default solver) and M-DPA (Adam, the
paper's solver) with one model, one sampler (EDGE's DDIM, overlap L/2), one guidance scale and the same
seeds, segments and stitching (`CompareConfig.stitching`) for every method. The protocol:

- N clips = windows after slicing: each long sequence of K segments (overlap L/2) is cross-fade assembled
  and re-sliced into single-segment windows with stride L/2, which gives K windows per sequence (the
  paper's ceil(N / (2K-1)) holds without overlap); ceil(N / K) sequences are drawn and the first N windows
  kept. Sequences cycle over the transition pairs (source class -> each target class).
- Ground truth: windows of the held-out split, balanced over the classes the generated windows cover, each
  class's pool split into two disjoint halves (alternating blocks of consecutive windows); the reference
  draw comes from one half and the Ground Truth row's draw from the other, with replacement when a half is
  smaller than the draw (said in the output).
  The pairs, counts, draws, seam and gradualness rules are `dpa_edge.protocol`'s (re-exported here).
- Scores (`dpa_edge.eval_scoring`, the same functions for every row): FID_k, FID_m and diversity of features
  from FK joint positions (`dpa_edge.metrics`; every FID is printed with its counts), the classifier's
  transition curves, the seams' velocity jumps and shape, control energy per denoising step.

Options for diagnosis (`CompareConfig`; `benchmarks/diagnostics/`): ``hold_target``, the ``step`` row,
``share_matched`` and ``stitching``. A second transition instrument (``fine_classifier``): a classifier of 10-frame
pieces, slid with that window, scores every row's transition again (``fine``); the 30-frame one averages a whole
segment, so a hard switch passes its rule. The command line uses the shipped classifiers by default
(`DEFAULT_CLASSIFIER_DIR`, `DEFAULT_FINE_CLASSIFIER_DIR`, beside the default model; ``--fine-classifier none``: no
fine one) when they fit the model; for another model's classes or segment length it trains both on the model's
training split and caches them in the model folder (``MODEL/classifier``, ``MODEL/classifier_10f``, each with its
held-out accuracy in ``accuracy.json``; reused while the data is the same).

Any model, its own data: the command line's ground truth is the held-out split of the data the model was trained
on (`dpa_edge.data.load_model_windows`: the folders its ``training.json`` records, or ``--aist-dir``,
``--amass-dir``, ``--humanml3d-index``); every class check runs before the classifiers are trained (`prepare`).

Generation (`dpa_edge.eval_generation`) shards the sequences over `accelerate` processes; the main process
gathers, scores (`dpa_edge.eval_scoring`) and writes. Two optional rows, M-DPA through a timeline of classes and
M-DPA continuing real clips: `dpa_edge.eval_rows`.

The scorecard at a chosen pace (``--paced``, `CompareConfig.paces`; `dpa_edge.pace_eval`): beside the rows above
(the paper's Table 1 protocol, unchanged), every method family set to each pace (``fast``, ``medium``, ``slow``:
crossing at 1/3, 1/2, 2/3) by its own knob, chosen on tuning seeds, then scored on the rows' seeds with
share-matched FIDs, seam scores and foot sliding: the JSON's ``paced`` and ``paced_config``. It needs the model
folder's calibration (``dpa-motion calibrate``) and the fine instrument (the pace's).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from dpa_edge import metrics
from dpa_edge.calibration import calibration_path, load_calibration
from dpa_edge.checks import check_choice
from dpa_edge.classifier import (
    DEFAULT_CLASSIFIER_DIR,
    DEFAULT_FINE_CLASSIFIER_DIR,
    DEFAULT_FINE_FRAMES,
    MIN_RISE,
    NO_FINE,
    RISE_LEVELS,
    MotionClassifier,
    cached_classifier,
    classifier_folders,
    held_out_accuracy,
    load_classifier,
)
from dpa_edge.data.sources import SplitWindows, load_model_windows
from dpa_edge.data.windows import WindowSet, cut_windows
from dpa_edge.eval_generation import Generation, check_inputs, generate, make_sampler, process_state
from dpa_edge.eval_rows import RowContext, extra_rows, held_target_conditions, waypoint_recognition
from dpa_edge.eval_scoring import add_gradualness, clip_classes, feature_fps, ground_truth, score_method
from dpa_edge.methods import (
    COMPARE_METHODS,
    DEFAULT_GUIDANCE_SCALE,
    DEFAULT_MDPA,
    DIAGNOSTIC_METHODS,
    EXTRA_ROWS,
    MDPAOptions,
    make_guidance,
    mdpa_options,
)
from dpa_edge.model import DanceDecoder
from dpa_edge.options import add_data_options, add_model_option, add_quiet_option, add_seed_option, parse_timeline_arg
from dpa_edge.pace_eval import (
    DEFAULT_EXPONENTS,
    PACES,
    PacedContext,
    check_calibration_pairs,
    check_exponents,
    check_paces,
    run_paced,
)
from dpa_edge.pretrained import DEFAULT_MODEL_DIR, PretrainedModel
from dpa_edge.protocol import (  # re-exported: the benchmarks and tests read them from here
    GRADUAL_FRACTION,
    SEAM_RADIUS,
    continuation_clips,
    gradualness,
    ground_truth_draws,
    protocol_counts,
    seam_frames,
    seam_metrics,
    share_matched_draw,
    timeline_waypoints,
    transition_pairs,
    velocity_jumps,
)
from dpa_edge.report import (
    format_paced_table,
    format_table,
    plot_figures,
    plot_pace_frontier,
    plot_seams,
    write_json,
)
from dpa_edge.representation import FPS, MinMaxNormalizer
from dpa_edge.sampling import DEFAULT_STITCHING, null_condition
from dpa_guidance.energy import STITCHINGS, check_stitching
from dpa_guidance.pace import Calibration

__all__ = [  # with names re-exported for the benchmarks and tests
    "DEFAULT_CLASSIFIER_DIR", "DEFAULT_FINE_CLASSIFIER_DIR", "DEFAULT_MDPA", "DIAGNOSTIC_METHODS", "EXTRA_ROWS",
    "FRAME_TIMES", "METHODS", "CompareConfig", "CompareInputs", "Instrument", "MDPAOptions", "build_parser",
    "check_compare_classes", "classifier_folders", "clip_classes", "model_instrument", "prepare",
    "compare", "continuation_clips", "ground_truth_draws", "gradualness", "load_classifier", "main", "make_guidance",
    "make_sampler", "null_condition", "paced_calibration", "parse_timeline_arg", "plot_figures", "process_state",
    "protocol_counts",
    "seam_frames", "seam_metrics", "share_matched_draw", "timeline_waypoints", "transition_pairs", "velocity_jumps",
    "waypoint_recognition", "write_json",
]

METHODS = COMPARE_METHODS
"""The compared methods in the table's order (`dpa_edge.methods.COMPARE_METHODS`; `CompareConfig.methods`)."""
FRAME_TIMES = ("data", "reference")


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
        batch_size: sequences per ``sample()`` call; max_batch_size: segments per model call.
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
        paces: the scorecard's paces (names of `dpa_edge.pace_eval.PACES`); None (default): no scorecard.
        pace_grid: the warp exponents the continuous knobs are tuned over (`dpa_edge.pace_eval.DEFAULT_EXPONENTS`).
        pace_tuning_sequences: tuning sequences per knob value (None: 2 per transition pair).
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
    max_batch_size: int | None = 1024
    gt_block: int = 6
    monotone_tolerance: float = 0.1
    methods: tuple[str, ...] = METHODS
    timeline: tuple[str, ...] | None = None
    timeline_segments: tuple[int, ...] | None = None
    continuation: bool = False
    hold_target: int = 1
    share_matched: bool = False
    stitching: str = DEFAULT_STITCHING
    paces: tuple[str, ...] | None = None
    pace_grid: tuple[float, ...] = DEFAULT_EXPONENTS
    pace_tuning_sequences: int | None = None

    def __post_init__(self) -> None:
        for name in ("num_clips", "num_segments", "num_inference_steps", "batch_size", "gt_block"):
            if int(getattr(self, name)) < (2 if name in ("num_clips", "num_segments") else 1):
                raise ValueError(f"`{name}` is too small, got {getattr(self, name)}")
        if int(self.seed) < 0:  # numpy's generators take seeds >= 0 only
            raise ValueError(f"`seed` must be >= 0, got {self.seed}")
        check_stitching(self.stitching)
        check_choice("frame_time", self.frame_time, FRAME_TIMES)
        check_choice("feature_set", self.feature_set, metrics.FEATURE_SETS)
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


def _describe(config: CompareConfig, model: DanceDecoder, pairs: list, counts: tuple[int, int], gt: dict,
              fine_classifier: MotionClassifier | None = None) -> dict:
    """The JSON's ``config``: every protocol setting, stated."""
    length = model.config.seq_len
    settings = asdict(config)
    if config.paces is None:  # no scorecard: the record of a comparison without one, as it was
        for key in ("paces", "pace_grid", "pace_tuning_sequences"):
            settings.pop(key)
    return {
        **settings, "mdpa": config.mdpa.as_dict(),
        "pairs": ["->".join(p) for p in pairs], "segment_length": length, "overlap": length // 2,
        "slice_stride": length // 2, "windows_per_sequence": counts[0], "num_sequences": counts[1],
        "sequence_seeds": [config.seed, config.seed + counts[1] - 1],
        "sampler": f"EDGE DDIM (cosine, clip x0, trailing), predictions stitched by {config.stitching}, state and "
                   "noise copied; same for all methods",
        "frame_time_seconds": 1 / feature_fps(config), "fps": FPS, "kinetic_acceleration": "reference",
        "diversity": "all pairs" if config.diversity_pairs is None else f"{config.diversity_pairs} sampled pairs",
        "features": "FK joint positions, root-relative (frame 0), Y-up", "gt_split": "held out (test)",
        "gt_draw": gt["draw"], "gt_with_replacement": any(v["with_replacement"] for v in gt["draw"].values()),
        "gradual_fraction": GRADUAL_FRACTION, "rise_levels": list(RISE_LEVELS), "min_rise": MIN_RISE,
        "num_processes": process_state().num_processes,
        "fine_instrument_frames": None if fine_classifier is None else fine_classifier.config.window,
        "seam_frames": seam_frames(config.num_segments, length, length // 2), "jerk_level": gt["jerk"]["level"],
        "jerk_window": gt["jerk"]["window"],
        "jerk_units": "metres / frame^3 (FlowMDM's PJ and AUJ; the level from the reference draw)",
        "gt_pseudo_seam": gt["jerk"]["pseudo_seam"], "seam_accel_radius": SEAM_RADIUS,
    }


def compare(model: DanceDecoder, normalizer: MinMaxNormalizer | None, classes: Sequence[str], gt_windows: WindowSet,
            classifier: MotionClassifier, config: CompareConfig | None = None,
            fine_classifier: MotionClassifier | None = None, calibration: Calibration | None = None,
            say: Callable[[str], None] | None = None) -> dict:
    """Run the protocol (module docstring) for every method of ``config.methods``; scored on the main process.

    Args:
        model: the class-conditioned denoiser, in eval mode.
        normalizer: the model's normaliser (its outputs are normalised features), or None.
        classes: the model's class names (class id = position).
        gt_windows: held-out data windows of the model's segment length.
        classifier: the motion classifier of the transition metrics (its classes include the pairs').
        config: the settings (default `CompareConfig()`).
        fine_classifier: a second instrument for the transition curves, trained on shorter windows and slid
            with them (`load_classifier` with ``frames``); its scores and gradualness go under each row's
            ``fine``. A 30-frame window averages a whole segment, so a hard switch rises over about as many
            frames as a ramp (`benchmarks/diagnostics/results/gradualness_instrument.md`).
        calibration: the model's calibrated response (`dpa_edge.calibration.load_calibration`), needed with
            ``config.paces`` (the scorecard's calibrated, mdpa and mdpa-adam rows).
        say: prints the scorecard's progress (None: silent).

    Returns:
        ``{"ground_truth": {...}, "methods": {method: {...}}, "config": {...}}`` (processes other than the
        main one return the same structure with empty ``methods``); with ``config.paces`` also ``"paced"``
        (``{pace: {method: {...}}}``, `dpa_edge.pace_eval.run_paced`) and ``"paced_config"``.

    Raises:
        ValueError: a model, classes or data that do not fit; with ``config.paces``, no fine instrument, no
            calibration or one that cannot pace the compared pairs (before any generation).
    """
    config = CompareConfig() if config is None else config
    check_inputs(model, classes, gt_windows)
    pairs = transition_pairs(classes, config.source, config.targets)
    if config.paces is not None:
        if fine_classifier is None:
            raise ValueError("the scorecard at a pace (`paces`) reads the pace with the fine instrument: give "
                             "`fine_classifier`")
        if calibration is None:
            raise ValueError("the scorecard at a pace (`paces`) needs the model's calibration (dpa-motion calibrate "
                             "--model DIR): give `calibration`")
        check_calibration_pairs(calibration, pairs, "the calibration")
    length = model.config.seq_len
    counts = protocol_counts(config.num_clips, config.num_segments, length, length // 2, length // 2)
    jobs = [(i, pairs[i % len(pairs)]) for i in range(counts[1])]
    cover = list(dict.fromkeys([pairs[0][0]] + [t for _, t in pairs]))
    gt = ground_truth(gt_windows, cover, config, classifier)
    state = process_state()
    model.to(state.device)
    setup = Generation(make_sampler(model, normalizer, config), {c: i for i, c in enumerate(classes)},
                        null_condition(model), model.config.nfeats, config, state.device)
    results, timing = {}, {}
    conditions = held_target_conditions(setup, config.hold_target) if config.hold_target > 1 else None
    for method in config.methods:
        start = time.perf_counter()
        records = generate(setup, method, jobs, conditions)
        for record in records:  # the held segments mix (target, target): report them as target weight 1
            record["weights"][:, config.num_segments - config.hold_target :] = 1.0
        if state.is_main_process:
            results[method] = score_method(records, normalizer, classifier, gt, config, length, fine_classifier)
        timing[method] = time.perf_counter() - start
    context = RowContext(setup, normalizer, classifier, gt_windows, gt, cover, jobs, length, fine_classifier)
    extra = extra_rows(context, classes, results, timing)
    add_gradualness({m: s for m, s in results.items() if m != "mdpa-timeline"})
    described = _describe(config, model, pairs, counts, gt, fine_classifier)
    out = {"ground_truth": gt["row"], "methods": results, "config": {**described, **extra, "seconds": timing}}
    if config.paces is not None:
        paced_context = PacedContext(setup, normalizer, classifier, fine_classifier, gt_windows, gt, cover, jobs,
                                     length, calibration)
        out["paced"], out["paced_config"] = run_paced(paced_context, config.paces, say)
    return out


# command line


def build_parser() -> argparse.ArgumentParser:
    """The ``python -m dpa_edge.evaluate`` (``dpa-motion compare``) arguments."""
    parser = argparse.ArgumentParser(prog="dpa-motion compare", description=__doc__.split("\n")[0])
    parser.add_argument("--num-clips", type=int, default=1000, help="N clips per method (default 1000)")
    add_seed_option(parser)  # sequence i uses seed + i
    parser.add_argument("--segments", type=int, default=5, help="K segments per long sequence (default 5)")
    parser.add_argument("--source", help="source class (default everyday)")
    parser.add_argument("--target", action="append", help="target class (repeat; default every other class)")
    parser.add_argument("--json", type=Path, help="write the results here")
    parser.add_argument("--plots", type=Path, help="write the figures into this folder")
    add_model_option(parser)
    add_data_options(parser)
    parser.add_argument("--classifier", type=Path,
                        help="classifier folder: loaded if present, else trained on the training split + saved "
                             "(default: the shipped one, dpa_edge/pretrained/classifier, when it knows the model's "
                             "classes and segment length; else one trained on the model's training split, cached "
                             "in MODEL/classifier)")
    parser.add_argument("--fine-classifier",
                        help="a second transition instrument on short windows (--fine-frames), the fine columns: "
                             "loaded if present, else trained on the training split cut to that length + saved "
                             "(default: the shipped 10-frame one, dpa_edge/pretrained/classifier_10f, when it fits "
                             f"the model, else one cached in MODEL/classifier_<frames>f; '{NO_FINE}': no fine "
                             "instrument)")
    parser.add_argument("--fine-frames", type=int, default=DEFAULT_FINE_FRAMES,
                        help=f"window of the fine instrument in frames (default {DEFAULT_FINE_FRAMES})")
    parser.add_argument("--guidance-scale", type=float, default=DEFAULT_GUIDANCE_SCALE,
                        help="CFG weight of every method (default 2)")
    parser.add_argument("--steps", type=int, default=50, help="DDIM steps (default 50)")
    parser.add_argument("--diversity-pairs", type=int, help="sampled pairs for diversity (default all pairs)")
    parser.add_argument("--methods", nargs="+", choices=METHODS + DIAGNOSTIC_METHODS, default=list(METHODS),
                        help="the rows (default: %(default)s; step, the hard switch, is a diagnostic row)")
    parser.add_argument("--batch-size", type=int, default=64, help="sequences per sample() call")
    parser.add_argument("--lam", type=float, default=DEFAULT_MDPA.lam, help="M-DPA overlap-cost weight")
    parser.add_argument("--energy-weighting", default=DEFAULT_MDPA.energy_weighting, help="M-DPA c_t")
    parser.add_argument("--trust-region", type=float, default=DEFAULT_MDPA.trust_region,
                        help="M-DPA exact-solver trust region (default %(default)s; <= 0: none)")
    parser.add_argument("--init", default=DEFAULT_MDPA.init, help="M-DPA initial weights")
    parser.add_argument("--threads", type=int, help="torch CPU threads (torch.set_num_threads)")
    parser.add_argument("--timeline", type=parse_timeline_arg, metavar="CLASS,CLASS,CLASS[,...]",
                        help="add an M-DPA row through 3 to K classes, e.g. everyday,martial,climb (waypoints evenly "
                             "spaced: 0, K//2, K-1 for three), or with segments: everyday:0,martial:2,climb:4")
    parser.add_argument("--continuation", action="store_true",
                        help="add an M-DPA row continuing real held-out clips of the source class (first segment)")
    parser.add_argument("--stitching", choices=STITCHINGS, default=DEFAULT_STITCHING,
                        help="how the overlapping predictions join, the same for every method (default %(default)s; "
                             "copy: EDGE's, segment k's tail overwrites k+1's head)")
    add_quiet_option(parser, "no progress bars or messages: only the table")
    paced = parser.add_argument_group(
        "the scorecard at a chosen pace", "every method family set to each pace by its own knob (chosen on tuning "
        "seeds), scored on the rows' seeds with share-matched FIDs, seams and foot sliding (the JSON's \"paced\"); "
        "needs the model folder's calibration.json (dpa-motion calibrate) and the fine instrument")
    paced.add_argument("--paced", nargs="?", const=",".join(PACES), type=_paces_arg, metavar="PACE,PACE,...",
                       help=f"run the scorecard at these paces (default, when given without a value: all of "
                            f"{', '.join(f'{n} = crossing at {v:.3g}' for n, v in PACES.items())})")
    paced.add_argument("--pace-tuning-sequences", type=int, metavar="N",
                       help="tuning sequences per knob value (default 2 per transition pair; their seeds are disjoint "
                            "from the scored ones)")
    paced.add_argument("--pace-grid", type=_exponents_arg, default=DEFAULT_EXPONENTS, metavar="A,A,...",
                       help="the warp exponents the continuous knobs are tuned over (default 0.35 .. 2.83, a factor "
                            "sqrt(2) apart)")
    diagnostics = parser.add_argument_group(
        "diagnostics", "options that exist to produce one diagnostic (benchmarks/diagnostics/), like the step row "
        "of --methods; the defaults are the protocol's")
    diagnostics.add_argument("--hold-target", type=int, default=1,
                             help="the last N segments are the target for every method (default 1, the paper's; 2: "
                                  "the whole last window, symmetric with the source)")
    diagnostics.add_argument("--share-matched", action="store_true",
                             help="also give every row's FIDs against GT windows with the class mix of its own "
                                  "windows")
    diagnostics.add_argument("--frame-time", choices=FRAME_TIMES, default="data",
                             help="kinetic frame time: 1/fps of the data (default) or the references' 1/60")
    diagnostics.add_argument("--feature-set", choices=metrics.FEATURE_SETS, default="aist",
                             help="the FID features: the AIST++ / Bailando++ ones (default) or the reconstruction "
                                  "of the paper's")
    return parser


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


def _check_timeline_arg(parser: argparse.ArgumentParser, args: argparse.Namespace,
                        classes: Sequence[str] | None = None) -> None:
    """Exit with a usage error (code 2) for a ``--timeline`` that `timeline_waypoints` refuses."""
    if args.timeline is None:
        return
    try:
        timeline_waypoints(args.timeline[0], args.segments, args.timeline[1], classes)
    except ValueError as error:
        parser.error(f"--timeline: {error}")


def _config_from_args(args: argparse.Namespace) -> CompareConfig:
    """The `CompareConfig` of parsed arguments (a ValueError for a NaN or infinite --trust-region)."""
    radius = args.trust_region
    if radius is not None and not math.isfinite(radius):
        raise ValueError(f"--trust-region must be a finite number (<= 0: none), got {radius}")
    mdpa = MDPAOptions(lam=args.lam, energy_weighting=args.energy_weighting, init=args.init,
                       trust_region=radius if radius is not None and radius > 0 else None)
    return CompareConfig(num_clips=args.num_clips, seed=args.seed, num_segments=args.segments, source=args.source,
                         targets=tuple(args.target) if args.target else None, guidance_scale=args.guidance_scale,
                         mdpa=mdpa, num_inference_steps=args.steps, frame_time=args.frame_time,
                         feature_set=args.feature_set, diversity_pairs=args.diversity_pairs,
                         batch_size=args.batch_size, methods=tuple(args.methods),
                         timeline=args.timeline[0] if args.timeline else None,
                         timeline_segments=args.timeline[1] if args.timeline else None,
                         continuation=args.continuation, hold_target=args.hold_target,
                         share_matched=args.share_matched, stitching=args.stitching, paces=args.paced,
                         pace_grid=args.pace_grid, pace_tuning_sequences=args.pace_tuning_sequences)


@dataclass(frozen=True)
class Instrument:
    """One transition instrument of the command line: the classifier, where it came from, its held-out accuracy."""

    classifier: MotionClassifier
    folder: Path | None
    held_out: dict | None = None  # known already when trained or cached here (`cached_classifier`)
    reused: bool | None = None  # whether a model's own classifier came from its cache (None: not one of those)


@dataclass(frozen=True)
class CompareInputs:
    """What `main` checked and loaded before the expensive work: the model, its own data, the instruments."""

    loaded: PretrainedModel
    split: SplitWindows
    classifier: Instrument
    fine: Instrument | None


def check_compare_classes(split: SplitWindows, cover: Sequence[str], model_dir: str | Path,
                          share_matched: bool = False) -> None:
    """Refuse data whose held-out split cannot give the comparison's ground truth, before any generation.

    Every compared class (`cover`: the source and the targets) needs two held-out windows (the two disjoint GT
    draws); with `share_matched`, every class of the model needs one (the matched draws may take any class).

    Raises:
        ValueError: naming each such class, its sequences and windows in both splits and what to do.
    """
    counts = split.summary.counts
    needs = {name: 2 for name in cover}
    if share_matched:
        needs = {**dict.fromkeys(split.classes, 1), **needs}
    problems = []
    for name, need in needs.items():
        test, train = counts["test"][name], counts["train"][name]
        if test["windows"] < need:
            problems.append(f"class {name!r} has {_count(test['windows'], 'held-out window')} (from "
                            f"{_count(test['sequences'], 'held-out sequence')}; training has "
                            f"{_count(train['sequences'], 'sequence')}, {_count(train['windows'], 'window')}) and "
                            f"needs at least {need}")  # fmt: skip
    if problems:
        why = ("the ground truth is two disjoint draws of each compared class's held-out windows"
               + (", and --share-matched draws from every class" if share_matched else ""))
        raise ValueError(f"the data of the model in {model_dir} cannot score this comparison: {'; '.join(problems)} "
                         f"({why}). Leave such a class out (--source, --target), or give it more or longer sequences "
                         "(the split holds out a fifth of each class's sequences, at least one of two) and retrain "
                         "the model on that data")  # fmt: skip


def _count(number: int, noun: str) -> str:
    """``1 window``, ``3 windows``."""
    return f"{number} {noun}{'' if number == 1 else 's'}"


def _check_instrument(classifier: MotionClassifier, needed: Sequence[str], data_classes: Sequence[str],
                      option: str, folder: Path | None, share_matched: bool) -> None:
    """Refuse a loaded classifier that does not know the compared classes (or, for --share-matched, the data's)."""
    unknown = [name for name in needed if name not in classifier.classes]
    if unknown:
        raise ValueError(f"{option}: the classifier in {folder} does not know the class(es) {unknown} (it knows "
                         f"{list(classifier.classes)}): pass one trained on the model's classes, or leave {option} "
                         "out to train one on the model's training split")  # fmt: skip
    foreign = [name for name in classifier.classes if name not in data_classes]
    if share_matched and foreign:
        raise ValueError(f"{option}: --share-matched draws data of every class the classifier in {folder} reads, "
                         f"and the model's data has no {foreign}: pass a classifier of the model's classes")


def prepare(args: argparse.Namespace, config: CompareConfig, loaded: PretrainedModel,
            say: Callable[[str], None]) -> CompareInputs:
    """Everything `compare` needs, every check done before the expensive work (the classifiers' training).

    The ground truth is the held-out split of the model's own data (`dpa_edge.data.load_model_windows`: the data
    its ``training.json`` records, or ``--aist-dir`` / ``--amass-dir`` / ``--humanml3d-index``). The transition
    instruments: ``--classifier`` / ``--fine-classifier`` folders, else the shipped ones when they fit the model,
    else classifiers trained on the model's training split and cached in the model folder
    (`dpa_edge.classifier.cache_folders`, `cached_classifier`: reused while the data is the same; the shipped
    model's folder is never written).

    Raises:
        ValueError, OSError: what is wrong (an unknown class, too few held-out windows, the data), named.
    """
    model, classes, directory = loaded.model, loaded.classes, Path(loaded.directory)
    length = model.config.seq_len
    try:
        pairs = transition_pairs(classes, config.source, config.targets)
    except ValueError as error:
        raise ValueError(f"--source / --target: {error} (the model in {directory})") from None
    cover = list(dict.fromkeys([pairs[0][0]] + [t for _, t in pairs]))
    needed = list(dict.fromkeys(cover + list(config.timeline or ())))
    use_fine = args.fine_classifier is None or str(args.fine_classifier).lower() != NO_FINE
    if use_fine and not 1 <= args.fine_frames <= length:
        raise ValueError(f"--fine-frames must be 1 .. the model's segment length {length}, got {args.fine_frames}")
    split = load_model_windows(directory, args.aist_dir, args.amass_dir, args.humanml3d_index, progress=say)
    if split.summary.window != length:
        raise ValueError(f"the model in {directory} has {length}-frame segments but its data record cuts "
                         f"{split.summary.window}-frame windows: its training.json does not belong to it")
    say(split.summary.table())
    for warning in split.summary.warnings():
        say(f"warning: {warning}")
    check_compare_classes(split, cover, directory, config.share_matched)
    shipped_model = directory.resolve() == DEFAULT_MODEL_DIR.resolve()
    folder, fine_folder, use_fine = classifier_folders(args.classifier, args.fine_classifier, args.fine_frames,
                                                       length, classes, None if shipped_model else directory)
    state = process_state()
    data = None if split.spec is None else split.spec.to_dict()
    wanted = [("--classifier", folder, None, args.classifier is not None)]
    if use_fine:
        wanted.append(("--fine-classifier", fine_folder, args.fine_frames, args.fine_classifier is not None))
    instruments: dict[str, Instrument] = {}
    for option, path, frames, given in wanted:  # the saved ones first: checked before any training
        shipped = path in (DEFAULT_CLASSIFIER_DIR, DEFAULT_FINE_CLASSIFIER_DIR)
        if path is not None and (shipped or given) and (path / "config.json").is_file():
            try:
                classifier = load_classifier(path, frames=frames)
            except ValueError as error:
                raise ValueError(f"{option}: {error}") from None
            _check_instrument(classifier, needed, classes, option, path, config.share_matched)
            instruments[option] = Instrument(classifier, path)
    untrained = [n for n in needed if split.summary.counts["train"][n]["windows"] == 0]
    if untrained and len(instruments) < len(wanted):
        raise ValueError(f"class(es) {untrained} have no training window in the model's data (the table above): the "
                         "transition classifier trained on that split cannot learn them; give the data the model was "
                         "trained on, a --classifier that knows them, or leave them out (--source, --target)")
    with state.main_process_first():  # several processes: the others reuse what the main one cached
        for option, path, frames, _ in wanted:  # the model's own: cached in its folder (or trained, not saved)
            if option not in instruments:
                classifier, record = cached_classifier(path, split.train, split.test, data=data, frames=frames,
                                                       save=state.is_main_process, report=say)  # fmt: skip
                instruments[option] = Instrument(classifier, path, record["held_out"], record["reused"])
    return CompareInputs(loaded, split, instruments["--classifier"], instruments.get("--fine-classifier"))


def model_instrument(loaded: PretrainedModel, aist_dir: str | None = None, amass_dir: str | None = None,
                     humanml3d_index: str | None = None, *, frames: int | None = None,
                     report: Callable[[str], None] | None = None) -> Instrument:
    """The transition classifier `main` uses for a model, for other commands (``dpa-motion calibrate``) to share.

    The shipped one when it knows the model's classes and window, else the one cached in the model folder
    (``classifier``, ``classifier_<frames>f``), trained there now on the model's own training split if it is
    missing or was trained on other data (`cached_classifier`; the folders replace the recorded ones as in
    `dpa_edge.data.load_model_windows`).

    Args:
        loaded: the model (`dpa_edge.cli.load_motion_model`).
        aist_dir: AIST++'s motions folder, if it moved (default: the model's record).
        amass_dir: the AMASS folder, likewise.
        humanml3d_index: HumanML3D's index.csv, likewise.
        frames: the fine instrument's window; None: the full-window classifier (the model's segment length).
        report: called with a line on what was loaded or trained and its held-out accuracy.
    """
    directory, length = Path(loaded.directory), loaded.model.config.seq_len
    if frames is not None and not 1 <= frames <= length:
        raise ValueError(f"`frames` must be 1 .. the model's segment length {length}, got {frames}")
    shipped_model = directory.resolve() == DEFAULT_MODEL_DIR.resolve()
    folders = classifier_folders(None, None, DEFAULT_FINE_FRAMES if frames is None else frames, length,
                                 loaded.classes, None if shipped_model else directory)  # fmt: skip
    folder = folders[0] if frames is None else folders[1]
    if folder in (DEFAULT_CLASSIFIER_DIR, DEFAULT_FINE_CLASSIFIER_DIR):
        return Instrument(load_classifier(folder, frames=frames), folder)
    split = load_model_windows(directory, aist_dir, amass_dir, humanml3d_index, progress=report)
    data = None if split.spec is None else split.spec.to_dict()
    state = process_state()
    with state.main_process_first():
        classifier, record = cached_classifier(folder, split.train, split.test, data=data, frames=frames,
                                               save=state.is_main_process, report=report)  # fmt: skip
    return Instrument(classifier, folder, record["held_out"], record["reused"])


def _instrument_config(name: str, instrument: Instrument | None, test: WindowSet) -> dict:
    """The JSON's record of one instrument: its folder, whether it was cached, its held-out accuracy."""
    if instrument is None:
        return {}
    classifier = instrument.classifier
    held_out = instrument.held_out
    if held_out is None:
        windows = test if name == "classifier" else cut_windows(test, classifier.config.window)
        held_out = held_out_accuracy(classifier, windows)
    return {f"{name}_held_out": held_out, f"{name}_dir": None if instrument.folder is None else str(instrument.folder),
            f"{name}_reused": instrument.reused}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the comparison on the shipped default model (or ``--model``) and its own held-out data (`prepare`)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    _check_timeline_arg(parser, args)
    try:
        config = _config_from_args(args)
    except ValueError as error:
        parser.error(str(error))
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    from dpa_edge.cli import load_motion_model  # here: dpa_edge.cli runs this module's main

    is_main = process_state().is_main_process
    say = print if is_main and not args.quiet else (lambda *_: None)
    try:
        loaded = load_motion_model(args.model)  # None: the shipped default
        _check_timeline_arg(parser, args, loaded.classes)
        calibration = None if config.paces is None else paced_calibration(args, config, loaded)
        inputs = prepare(args, config, loaded, say)
    except (ValueError, OSError) as error:
        print(f"{parser.prog}: error: {error}", file=sys.stderr)
        return 2
    gt_windows = inputs.split.test
    results = compare(loaded.model, loaded.normalizer, loaded.classes, gt_windows, inputs.classifier.classifier,
                      config, None if inputs.fine is None else inputs.fine.classifier, calibration, say)
    if not is_main:
        return 0
    results["config"].update({
        "model_dir": str(loaded.directory), "data": None if inputs.split.spec is None else inputs.split.spec.to_dict(),
        "gt_data": "the held-out split of the model's own data (config.data)",
        "held_out_windows": inputs.split.summary.windows("test"),
        "train_windows": inputs.split.summary.windows("train"),
        **_instrument_config("classifier", inputs.classifier, gt_windows),
        **_instrument_config("fine_classifier", inputs.fine, gt_windows),
    })
    if "paced" in results:
        print("## The paper's Table 1 protocol (per-window FID against class-balanced held-out windows)\n")
    print(format_table(results))
    if "paced" in results:
        print("\n## At a chosen pace (the scorecard: share-matched FID, every family at the same crossing)\n")
        print(format_paced_table(results))
    if args.json is not None:
        say(f"wrote {write_json(results, args.json)}")
    if args.plots is not None:
        paths = [*plot_figures(results, args.plots), plot_seams(results, args.plots)]
        if "paced" in results:
            paths.append(plot_pace_frontier(results, args.plots))
        for path in paths:
            say(f"wrote {path}")
    return 0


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


if __name__ == "__main__":
    raise SystemExit(main())
