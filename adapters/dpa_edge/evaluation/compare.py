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
  The pairs, counts, draws, seam and gradualness rules are `dpa_edge.evaluation.protocol`'s (re-exported here).
- Scores (`dpa_edge.evaluation.scoring`, the same functions for every row): FID_k, FID_m and diversity of features
  from FK joint positions (`dpa_edge.evaluation.metrics`; every FID is printed with its counts), the classifier's
  transition curves, the seams' velocity jumps and shape, control energy per denoising step.

Options for diagnosis (`CompareConfig`; `benchmarks/diagnostics/`): ``hold_target``, the ``step`` row,
``share_matched`` and ``stitching``. A second transition instrument (``fine_classifier``): a classifier of 10-frame
pieces, slid with that window, scores every row's transition again (``fine``); the 30-frame one averages a whole
segment, so a hard switch passes its rule.

This module holds `CompareConfig`, `compare` and its command line (``dpa-motion compare``, `main`); the parts:

- `inputs`: the model's own held-out data, the class checks, the instruments, checked first (`prepare`).
- `dpa_edge.evaluation.generate`: the sampler and every row's sequences, sharded over `accelerate` processes.
- `dpa_edge.evaluation.scoring`: the scores, the same functions for every row and the Ground Truth.
- `rows`: the optional rows (M-DPA through a timeline, M-DPA continuing real clips), ``hold_target``.
- `scorecard`: the scorecard at a chosen pace (``--paced``, `CompareConfig.paces`; beside the rows above).
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import torch

from dpa_edge.data.windows import WindowSet
from dpa_edge.evaluation import metrics
from dpa_edge.evaluation.classifier import MotionClassifier  # re-exported: the benchmarks and tests read them here
from dpa_edge.evaluation.config import FRAME_TIMES, METHODS, CompareConfig
from dpa_edge.evaluation.generate import Generation, check_inputs, generate, in_turns, make_sampler, process_state
from dpa_edge.evaluation.inputs import (
    CompareInputs,
    Instrument,
    add_instrument_options,
    check_compare_classes,
    inputs_record,
    model_instrument,
    prepare,
)
from dpa_edge.evaluation.instruments import (
    DEFAULT_CLASSIFIER_DIR,
    DEFAULT_FINE_CLASSIFIER_DIR,
    classifier_folders,
    load_classifier,
)
from dpa_edge.evaluation.protocol import (  # re-exported: the benchmarks and tests read them from here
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
from dpa_edge.evaluation.report import (
    format_paced_table,
    format_table,
    plot_figures,
    plot_pace_frontier,
    plot_seams,
    write_json,
)
from dpa_edge.evaluation.rows import RowContext, extra_rows, held_target_conditions, waypoint_recognition
from dpa_edge.evaluation.scorecard import (
    PacedContext,
    add_paced_options,
    check_paced_inputs,
    paced_calibration,
    run_paced,
)
from dpa_edge.evaluation.scoring import add_gradualness, clip_classes, describe_protocol, ground_truth, score_method
from dpa_edge.generation.methods import (
    DEFAULT_GUIDANCE_SCALE,
    DEFAULT_MDPA,
    DIAGNOSTIC_METHODS,
    EXTRA_ROWS,
    MDPAOptions,
    make_guidance,
)
from dpa_edge.generation.sampler import DEFAULT_STITCHING, null_condition
from dpa_edge.model.compile import compile_model, resolve_dtype
from dpa_edge.model.network import DanceDecoder
from dpa_edge.model.pretrained import load_motion_model
from dpa_edge.model.representation import MinMaxNormalizer
from dpa_edge.options import (
    add_data_options,
    add_model_option,
    add_quiet_option,
    add_seed_option,
    add_speed_options,
    parse_timeline_arg,
)
from dpa_guidance.energy import STITCHINGS
from dpa_guidance.pace import Calibration

__all__ = [  # with names re-exported for the benchmarks and tests
    "DEFAULT_CLASSIFIER_DIR", "DEFAULT_FINE_CLASSIFIER_DIR", "DEFAULT_MDPA", "DIAGNOSTIC_METHODS", "EXTRA_ROWS",
    "FRAME_TIMES", "METHODS", "CompareConfig", "CompareInputs", "Instrument", "MDPAOptions", "build_parser",
    "check_compare_classes", "classifier_folders", "clip_classes", "model_instrument", "prepare", "compare",
    "continuation_clips", "ground_truth_draws", "gradualness", "load_classifier", "main", "make_guidance",
    "make_sampler", "null_condition", "paced_calibration", "parse_timeline_arg", "plot_figures", "process_state",
    "protocol_counts", "seam_frames", "seam_metrics", "share_matched_draw", "timeline_waypoints", "transition_pairs",
    "velocity_jumps", "waypoint_recognition", "write_json",
]
def compare(model: DanceDecoder, normalizer: MinMaxNormalizer | None, classes: Sequence[str], gt_windows: WindowSet,
            classifier: MotionClassifier, config: CompareConfig | None = None,
            fine_classifier: MotionClassifier | None = None, calibration: Calibration | None = None,
            say: Callable[[str], None] | None = None) -> dict:
    """Run the protocol (module docstring) for every method of ``config.methods``; scored in turns by the processes.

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
        calibration: the model's calibrated response (`dpa_edge.evaluation.calibration.load_calibration`), needed with
            ``config.paces`` (the scorecard's calibrated, mdpa and mdpa-adam rows).
        say: prints the scorecard's progress (None: silent).

    Returns:
        ``{"ground_truth": {...}, "methods": {method: {...}}, "config": {...}}`` (processes other than the
        main one return the same structure with empty ``methods``); with ``config.paces`` also ``"paced"``
        (``{pace: {method: {...}}}``, `dpa_edge.evaluation.scorecard.run_paced`) and ``"paced_config"``.

    Raises:
        ValueError: a model, classes or data that do not fit; with ``config.paces``, no fine instrument, no
            calibration or one that cannot pace the compared pairs (before any generation).
    """
    config = CompareConfig() if config is None else config
    check_inputs(model, classes, gt_windows)
    pairs = transition_pairs(classes, config.source, config.targets)
    if config.paces is not None:
        check_paced_inputs(fine_classifier, calibration, pairs)
    length = model.config.seq_len
    counts = protocol_counts(config.num_clips, config.num_segments, length, length // 2, length // 2)
    jobs = [(i, pairs[i % len(pairs)]) for i in range(counts[1])]
    cover = list(dict.fromkeys([pairs[0][0]] + [t for _, t in pairs]))
    gt = ground_truth(gt_windows, cover, config, classifier)
    state = process_state()
    model.to(state.device)
    if config.compiled:
        model = compile_model(model)
    setup = Generation(make_sampler(model, normalizer, config), {c: i for i, c in enumerate(classes)},
                        null_condition(model), model.config.nfeats, config, state.device)
    generated, timing = {}, {}
    conditions = held_target_conditions(setup, config.hold_target) if config.hold_target > 1 else None
    for method in config.methods:
        start = time.perf_counter()
        records = generate(setup, method, jobs, conditions)
        for record in records:  # the held segments mix (target, target): report them as target weight 1
            record["weights"][:, config.num_segments - config.hold_target :] = 1.0
        generated[method] = records
        timing[method] = time.perf_counter() - start
    scored = in_turns({method: functools.partial(score_method, records, normalizer, classifier, gt, config, length,
                                                 fine_classifier) for method, records in generated.items()})
    results = {method: scores for method, (scores, _) in scored.items()} if state.is_main_process else {}
    for method, (_, seconds) in scored.items():  # a row's seconds: its generation and its scoring
        timing[method] += seconds
    context = RowContext(setup, normalizer, classifier, gt_windows, gt, cover, jobs, length, fine_classifier)
    extra = extra_rows(context, classes, results, timing)
    add_gradualness({m: s for m, s in results.items() if m != "mdpa-timeline"})
    described = describe_protocol(config, length, pairs, counts, gt, fine_classifier)
    described["max_batch_size"] = setup.sampler.max_batch_size  # as resolved for the device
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
    add_instrument_options(parser)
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
    parser.add_argument("--rotation-projection", action=argparse.BooleanOptionalAction, default=True,
                        help="project every x0 estimate's 6D rotations onto proper ones, as dpa-motion does "
                             "(default on; --no-rotation-projection: EDGE's sampler as it is)")
    add_speed_options(parser)
    add_quiet_option(parser, "no progress bars or messages: only the table")
    add_paced_options(parser)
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
                         share_matched=args.share_matched, stitching=args.stitching,
                         rotation_projection=args.rotation_projection, paces=args.paced,
                         pace_grid=args.pace_grid, pace_tuning_sequences=args.pace_tuning_sequences,
                         compiled=args.compile, dtype=args.dtype)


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
    is_main = process_state().is_main_process
    say = print if is_main and not args.quiet else (lambda *_: None)
    try:
        resolve_dtype(config.dtype, process_state().device)  # refused before any work where not native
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
    results["config"].update(inputs_record(inputs))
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


if __name__ == "__main__":
    raise SystemExit(main())
