"""The paper's evaluation (section 5.3, Table 1, section 6) and what it does not measure.

`compare` runs Ground Truth, Linear, Sigmoid, Sine, M-DPA (exact, the default solver) and M-DPA (Adam, the
paper's solver) with one model, one sampler (EDGE's DDIM, hard stitching, overlap L/2), one guidance scale
and the same seeds, segments and stitching for every method. The protocol:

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

Protocol options for diagnosis (`benchmarks/diagnostics/results/compare_held_target.md`): ``hold_target=2``
(``--hold-target 2``) holds the target over the last two segments for every method, so the whole last window is
the target as the whole first one is the source (hard stitching gives the paper's pinned last segment only its
last L - o frames); the ``step`` row (``--methods ... step``) switches to the target right after the source
segment, the abrupt reference that per-window FID rewards. ``share_matched=True`` (``--share-matched``) also
scores every row against data windows with the class mix the classifier reads in its own windows
(`share_matched_draw`), which separates how data-like the windows are from which classes they show. A second
transition instrument (``fine_classifier``, ``--fine-classifier DIR``, on by default): a classifier trained on
10-frame pieces of the training windows, slid with that window, scores every row's transition again (``fine`` in
each row, its own gradualness against linear's); the 30-frame instrument averages a whole segment, so a hard switch
passes its rule. The command line uses the shipped classifiers by default (`DEFAULT_CLASSIFIER_DIR`,
`DEFAULT_FINE_CLASSIFIER_DIR`, beside the default model); ``--fine-classifier none`` turns the fine one off.
``stitching="average"`` (``--stitching average``) averages the overlapping predictions of every method instead of
copying segment k's tail into k+1's head (`benchmarks/diagnostics/results/compare_average_stitching.md`).

Generation (`dpa_edge.eval_generation`) shards the sequences over `accelerate` processes; the main process
gathers, scores (`dpa_edge.eval_scoring`) and writes.

Two optional rows (issue 9), M-DPA through a timeline of classes and M-DPA continuing real clips: `dpa_edge.eval_rows`.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from dpa_edge import metrics
from dpa_edge.checks import check_choice
from dpa_edge.classifier import (
    DEFAULT_CLASSIFIER_DIR,
    DEFAULT_FINE_CLASSIFIER_DIR,
    MIN_RISE,
    RISE_LEVELS,
    MotionClassifier,
    accuracy,
    load_classifier,
)
from dpa_edge.data.windows import WindowSet, cut_windows
from dpa_edge.eval_generation import Generation, generate, make_sampler, process_state
from dpa_edge.eval_rows import RowContext, extra_rows, held_target_conditions, waypoint_recognition
from dpa_edge.eval_scoring import add_gradualness, clip_classes, feature_fps, ground_truth, score_method
from dpa_edge.methods import (
    COMPARE_METHODS,
    DEFAULT_GUIDANCE_SCALE,
    DEFAULT_MDPA,
    DIAGNOSTIC_METHODS,
    EXTRA_ROWS,
    MDPA_OPTIONAL_KNOBS,
    make_guidance,
)
from dpa_edge.model import DanceDecoder
from dpa_edge.options import add_model_option, add_quiet_option, add_seed_option
from dpa_edge.pretrained import load_default, load_pretrained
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
from dpa_edge.report import format_table, plot_figures, plot_seams, write_json
from dpa_edge.representation import FPS, MinMaxNormalizer
from dpa_edge.sampling import DEFAULT_STITCHING, null_condition
from dpa_edge.timelines import split_timeline
from dpa_guidance.energy import STITCHINGS, check_stitching

__all__ = [
    "DEFAULT_CLASSIFIER_DIR",
    "DEFAULT_FINE_CLASSIFIER_DIR",
    "EXTRA_ROWS",
    "FRAME_TIMES",
    "METHODS",
    "DIAGNOSTIC_METHODS",
    "CompareConfig",
    "build_parser",
    "clip_classes",
    "compare",
    "continuation_clips",
    "ground_truth_draws",
    "gradualness",
    "load_classifier",
    "load_model",
    "main",
    "make_guidance",
    "make_sampler",
    "null_condition",
    "plot_figures",
    "process_state",
    "write_json",
    "parse_timeline_arg",
    "protocol_counts",
    "seam_frames",
    "seam_metrics",
    "share_matched_draw",
    "timeline_waypoints",
    "transition_pairs",
    "velocity_jumps",
    "waypoint_recognition",
]

METHODS = COMPARE_METHODS
"""The compared methods in the table's order (`dpa_edge.methods.COMPARE_METHODS`; `CompareConfig.methods`)."""
FRAME_TIMES = ("data", "reference")
FINE_FRAMES = 10
"""Default window of the fine transition instrument (`compare`'s ``fine_classifier``): a third of a second."""
NO_FINE = "none"
"""``--fine-classifier none``: no fine transition instrument (no ``fine`` scores)."""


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
        mdpa: M-DPA's knobs (`DEFAULT_MDPA` keys), for both solvers (the Adam solver ignores trust_region).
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
            segments. Not with the optional rows.
        timeline: class names of the ``mdpa-timeline`` row (3 to K of them; None: no such row).
        timeline_segments: their waypoint segments (default evenly spaced, `timeline_waypoints`).
        continuation: add the ``mdpa-continuation`` row (held-out source clips continued).
        share_matched: also score every row against a GT draw with the class mix the classifier reads in its
            windows (``fid_k_matched``, ``fid_m_matched``; `share_matched_draw`).
        stitching: how every method's mixed predictions agree on the overlaps (`dpa_guidance.stitching`):
            ``"crossfade"`` (default, `DEFAULT_STITCHING`), ``"average"`` or ``"copy"`` (EDGE's, the paper's:
            segment k's tail overwrites k+1's head).
    """

    num_clips: int = 1000
    seed: int = 0
    num_segments: int = 5
    source: str | None = None
    targets: tuple[str, ...] | None = None
    guidance_scale: float = DEFAULT_GUIDANCE_SCALE
    mdpa: dict = field(default_factory=lambda: dict(DEFAULT_MDPA))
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
        extra = sorted(set(self.mdpa) - set(DEFAULT_MDPA) - set(MDPA_OPTIONAL_KNOBS))
        if extra:
            raise ValueError(f"`mdpa` takes {sorted(DEFAULT_MDPA)} (+ {', '.join(MDPA_OPTIONAL_KNOBS)}), got {extra}")
        if self.timeline is not None:
            timeline_waypoints(self.timeline, self.num_segments, self.timeline_segments)
        elif self.timeline_segments is not None:
            raise ValueError("`timeline_segments` needs `timeline` (the class names of the waypoints)")


# the comparison


def _check_inputs(model: DanceDecoder, classes: Sequence[str], windows: WindowSet) -> None:
    """Refuse a model whose classes or window length do not match the data."""
    if not model.is_class_conditional or model.config.num_classes != len(classes):
        raise ValueError(f"`model` must be class-conditioned on {len(classes)} classes ({list(classes)}), got "
                         f"num_classes={model.config.num_classes}")
    if windows.local_rotations.shape[1] != model.config.seq_len:
        raise ValueError(f"the data windows have {windows.local_rotations.shape[1]} frames, the model's segments "
                         f"{model.config.seq_len}")


def _describe(config: CompareConfig, model: DanceDecoder, pairs: list, counts: tuple[int, int], gt: dict,
              fine_classifier: MotionClassifier | None = None) -> dict:
    """The JSON's ``config``: every protocol setting, stated."""
    length = model.config.seq_len
    return {
        **asdict(config),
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
            fine_classifier: MotionClassifier | None = None) -> dict:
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

    Returns:
        ``{"ground_truth": {...}, "methods": {method: {...}}, "config": {...}}`` (processes other than the
        main one return the same structure with empty ``methods``).
    """
    config = CompareConfig() if config is None else config
    _check_inputs(model, classes, gt_windows)
    pairs = transition_pairs(classes, config.source, config.targets)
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
    return {"ground_truth": gt["row"], "methods": results, "config": {**described, **extra, "seconds": timing}}


# command line


def load_model(directory: str | Path | None = None) -> tuple[DanceDecoder, MinMaxNormalizer, tuple[str, ...]]:
    """A model folder (`dpa_edge.pretrained.load_pretrained`) or, with None, the shipped default (`load_default`).

    Returns:
        ``(model in eval mode, normaliser, class names)``.
    """
    loaded = load_default() if directory is None else load_pretrained(directory)
    return loaded.model, loaded.normalizer, loaded.classes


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
    parser.add_argument("--classifier", type=Path,
                        help="classifier folder: loaded if present, else trained on the training split + saved "
                             "(default: the shipped one, dpa_edge/pretrained/classifier)")
    parser.add_argument("--fine-classifier",
                        help="a second transition instrument on short windows (--fine-frames), the fine columns: "
                             "loaded if present, else trained on the training split cut to that length + saved "
                             "(default: the shipped 10-frame one, dpa_edge/pretrained/classifier_10f; "
                             f"'{NO_FINE}': no fine instrument)")
    parser.add_argument("--fine-frames", type=int, default=FINE_FRAMES,
                        help=f"window of the fine instrument in frames (default {FINE_FRAMES})")
    parser.add_argument("--guidance-scale", type=float, default=DEFAULT_GUIDANCE_SCALE,
                        help="CFG weight of every method (default 2)")
    parser.add_argument("--steps", type=int, default=50, help="DDIM steps (default 50)")
    parser.add_argument("--frame-time", choices=FRAME_TIMES, default="data",
                        help="kinetic frame time: 1/fps of the data (default) or the references' 1/60")
    parser.add_argument("--feature-set", choices=metrics.FEATURE_SETS, default="aist")
    parser.add_argument("--diversity-pairs", type=int, help="sampled pairs for diversity (default all pairs)")
    parser.add_argument("--methods", nargs="+", choices=METHODS + DIAGNOSTIC_METHODS, default=list(METHODS))
    parser.add_argument("--hold-target", type=int, default=1,
                        help="the last N segments are the target for every method (default 1, the paper's; 2: the "
                             "whole last window, symmetric with the source)")
    parser.add_argument("--batch-size", type=int, default=64, help="sequences per sample() call")
    parser.add_argument("--lam", type=float, default=DEFAULT_MDPA["lam"], help="M-DPA overlap-cost weight")
    parser.add_argument("--energy-weighting", default=DEFAULT_MDPA["energy_weighting"], help="M-DPA c_t")
    parser.add_argument("--trust-region", type=float, default=DEFAULT_MDPA["trust_region"],
                        help="M-DPA exact-solver trust region (default %(default)s; <= 0: none)")
    parser.add_argument("--init", default=DEFAULT_MDPA["init"], help="M-DPA initial weights")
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
    parser.add_argument("--share-matched", action="store_true",
                        help="also give every row's FIDs against GT windows with the class mix of its own windows")
    return parser


def parse_timeline_arg(text: str) -> tuple[tuple[str, ...], tuple[int, ...] | None]:
    """``--timeline`` (`dpa_edge.timelines.split_timeline`): names and segments (None for ``a,b,c``).

    ``"a,b,c"`` -> names and None; ``"a:0,b:2,c:4"`` -> names and segments; an argparse error (exit code 2) if it
    is malformed.
    """
    try:
        return split_timeline(text)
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
    mdpa = {"lam": args.lam, "energy_weighting": args.energy_weighting, "init": args.init,
            "trust_region": radius if radius is not None and radius > 0 else None}
    return CompareConfig(num_clips=args.num_clips, seed=args.seed, num_segments=args.segments, source=args.source,
                         targets=tuple(args.target) if args.target else None, guidance_scale=args.guidance_scale,
                         mdpa=mdpa, num_inference_steps=args.steps, frame_time=args.frame_time,
                         feature_set=args.feature_set, diversity_pairs=args.diversity_pairs,
                         batch_size=args.batch_size, methods=tuple(args.methods),
                         timeline=args.timeline[0] if args.timeline else None,
                         timeline_segments=args.timeline[1] if args.timeline else None,
                         continuation=args.continuation, hold_target=args.hold_target,
                         share_matched=args.share_matched, stitching=args.stitching)


def _shipped_fits(directory: Path, window: int, classes: Sequence[str]) -> bool:
    """Whether the shipped classifier in `directory` reads `window`-frame windows and knows every class of `classes`."""
    config = json.loads((directory / "config.json").read_text(encoding="utf-8"))
    return config.get("window") == window and set(classes) <= set(config.get("classes", ()))


def classifier_folders(args: argparse.Namespace, window: int,
                       classes: Sequence[str]) -> tuple[Path | None, Path | None, bool]:
    """The folders of the transition instruments: ``(classifier, fine classifier, whether the fine one is used)``.

    Without ``--classifier`` / ``--fine-classifier`` they are the shipped ones (`DEFAULT_CLASSIFIER_DIR`,
    `DEFAULT_FINE_CLASSIFIER_DIR`) when those fit the model (its window, ``--fine-frames``, its classes), else None
    (`load_classifier` trains one on the training split without saving it); ``--fine-classifier none``: no fine one.
    """
    folder = args.classifier
    if folder is None and _shipped_fits(DEFAULT_CLASSIFIER_DIR, window, classes):
        folder = DEFAULT_CLASSIFIER_DIR
    if args.fine_classifier is not None and args.fine_classifier.lower() == NO_FINE:
        return folder, None, False
    fine = None if args.fine_classifier is None else Path(args.fine_classifier)
    if fine is None and _shipped_fits(DEFAULT_FINE_CLASSIFIER_DIR, args.fine_frames, classes):
        fine = DEFAULT_FINE_CLASSIFIER_DIR
    return folder, fine, True


def main(argv: Sequence[str] | None = None) -> int:
    """Run the comparison on the shipped default model (or ``--model``) and the embedded data."""
    from dpa_edge.data import embedded_windows

    parser = build_parser()
    args = parser.parse_args(argv)
    _check_timeline_arg(parser, args)
    try:
        config = _config_from_args(args)
    except ValueError as error:
        parser.error(str(error))
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    model, normalizer, classes = load_model(args.model)
    _check_timeline_arg(parser, args, classes)
    gt_windows = embedded_windows("test", window=model.config.seq_len)
    folder, fine_folder, use_fine = classifier_folders(args, model.config.seq_len, classes)
    folders = [folder] + ([fine_folder] if use_fine else [])
    train_windows = None
    if any(path is None or not (path / "config.json").is_file() for path in folders):
        train_windows = embedded_windows("train", window=model.config.seq_len)
    classifier = load_classifier(folder, train_windows)
    fine = None
    if use_fine:
        try:
            fine = load_classifier(fine_folder, train_windows, frames=args.fine_frames)
        except ValueError as error:
            parser.error(f"--fine-classifier: {error}")
    results = compare(model, normalizer, classes, gt_windows, classifier, config, fine)
    if not process_state().is_main_process:
        return 0
    results["config"]["classifier_held_out"] = accuracy(classifier, gt_windows)
    if fine is not None:
        results["config"]["fine_classifier_held_out"] = accuracy(fine, cut_windows(gt_windows, args.fine_frames))
    print(format_table(results))
    say = (lambda *_: None) if args.quiet else print
    if args.json is not None:
        say(f"wrote {write_json(results, args.json)}")
    if args.plots is not None:
        for path in [*plot_figures(results, args.plots), plot_seams(results, args.plots)]:
            say(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
