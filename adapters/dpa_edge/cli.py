"""``dpa-motion``: class-to-class motion transitions from the command line (and the functions behind it).

Subcommands: ``classes``, ``transition``, ``calibrate`` (the model's response for a pace, `dpa_edge.calibration`),
``compare`` (evaluation, `dpa_edge.evaluate`), ``train`` (`dpa_edge.train`) and ``demo``. Sampling is EDGE's own
long-form sampler (`edge_sampling_preset`: DDIM, cosine schedule, eta 1, overlap L/2, eps re-derived from the
clipped x0) with the model's segment length; only the mixing weights differ between methods. ``transition`` goes
from ``--source`` to ``--target`` or along a ``--timeline`` of classes (`dpa_edge.timelines`: at segment indices,
``everyday:0,dance:4,martial:8``, or evenly spaced, ``everyday,dance,martial``), and may ``--continue-from`` a
motion clip (`dpa_edge.continuation`: the output starts with the clip's last frames) or ``--stream W`` a long
sequence window by window (`LongRangeSampler.stream`: one window's memory and time per segment). ``--method
calibrated --profile P`` sets the pace (`dpa_guidance.pace`): the perceived progress follows the profile P
(``linear``, ``ease-in-out`` or values ``0,...,1``) through the model folder's ``calibration.json``, which
``calibrate`` writes. Mistakes a person can make (an unknown class, method, profile or file type, a bad model
directory or clip, a malformed timeline, fewer than 2 segments, 0 steps, a window under 2 segments, a pace for a
model without calibration) end with a message, a non-zero exit code and no output file.
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from dpa_edge.assembly import AssembledMotion
from dpa_edge.calibration import DEFAULT_GRID, DEFAULT_SAMPLES, calibrate_model, calibrated_pace, calibration_path
from dpa_edge.continuation import CLIP_EXTENSIONS, Clip, read_clip
from dpa_edge.export import (
    GLTF_EXTENSIONS,
    MOTION_EXTENSIONS,
    SUPPORTED_EXTENSIONS,
    check_extension,
    mp4_available,
    write_motion,
    write_video,
)
from dpa_edge.launch import COMMAND_HELP, DESCRIPTION, PROG
from dpa_edge.methods import DEFAULT_GUIDANCE_SCALE, METHOD_TITLES, METHODS, PACE_METHODS, make_guidance
from dpa_edge.methods import check_method as _check_method_name
from dpa_edge.options import add_data_options, add_model_option, add_quiet_option, add_seed_option, add_speed_options
from dpa_edge.pretrained import DEFAULT_MODEL_DIR, PretrainedModel, load_pretrained
from dpa_edge.sampling import DEFAULT_STITCHING
from dpa_edge.timelines import TIMELINE_EXAMPLE, format_timeline, parse_timeline
from dpa_guidance import SampleResult, StreamedSegment
from dpa_guidance.pace import DEFAULT_PROFILE, PROFILES, Profile, parse_profile
from dpa_guidance.stitching import STITCHINGS, overlap_add
from dpa_guidance.timeline import check_timeline_indices

if TYPE_CHECKING:  # matplotlib is imported only when something is rendered
    from dpa_edge.render import Panel
    from dpa_guidance.pace import CalibratedSchedule

__all__ = [
    "METHODS",
    "Transition",
    "UsageError",
    "build_parser",
    "check_method",
    "class_id",
    "generate_transition",
    "load_motion_model",
    "main",
    "make_guidance",
    "format_timeline",
    "parse_timeline",
    "resolve_segments",
    "timeline_arg",
]

DELEGATED = {"compare": "dpa_edge.evaluate", "train": "dpa_edge.train"}
"""Subcommands whose parser and main live in another module, imported only when used."""


DEFAULT_SEGMENTS, DEFAULT_STEPS = 6, 50
TRANSITION_METHODS = METHODS + PACE_METHODS
"""The methods of ``dpa-motion transition``: `METHODS` and the calibrated schedule of a pace."""


class UsageError(ValueError):
    """A mistake in what the user asked for: reported as one line on stderr, exit code 2."""


def load_motion_model(directory: str | Path | None = None) -> PretrainedModel:
    """Load a model directory (`dpa_edge.pretrained` layout), or the shipped default with ``None``.

    Raises:
        UsageError: naming the directory, when it is missing, incomplete, unreadable or not class-conditioned.
    """
    hint = " (the shipped model is missing: reinstall dpa-guidance, or pass --model DIR)" if directory is None else ""
    directory = DEFAULT_MODEL_DIR if directory is None else Path(directory)
    try:
        loaded = load_pretrained(directory)
    except (FileNotFoundError, ValueError) as error:  # these name the directory already
        raise UsageError(f"{error}{hint if not directory.is_dir() else ''}") from None
    except Exception as error:  # a corrupt file fails in many ways (JSON, safetensors, shapes): name the directory
        raise UsageError(f"cannot load the model in {str(directory)!r}: {error}") from error
    if not loaded.model.is_class_conditional:
        raise UsageError(f"the model in {str(directory)!r} is conditioned on features, not on classes")
    return loaded


def class_id(motion_model: PretrainedModel, name: str) -> int:
    """The model's id of class `name` (a UsageError listing the valid names if unknown)."""
    if name not in motion_model.classes:
        raise UsageError(f"unknown class {name!r}; the model's classes are: {', '.join(motion_model.classes)}")
    return motion_model.classes.index(name)


def check_method(method: str) -> str:
    """`method` if it is one of `METHODS` (`dpa_edge.methods.check_method`), else a UsageError listing them."""
    try:
        return _check_method_name(method)
    except ValueError as error:
        raise UsageError(str(error)) from None


@dataclass(frozen=True)
class StreamedRun:
    """What a streamed transition keeps of its windows (`LongRangeSampler.stream`): no whole-run records."""

    window_segments: int
    commit_segments: int
    weights: torch.Tensor  # (steps, K): each segment's mixing weight at every step of the window that committed it
    timesteps: torch.Tensor  # (steps,) every window's


@dataclass(frozen=True)
class Transition:
    """A sampled transition: the assembled motion, the sampler's per-step records and the settings used."""

    motion: AssembledMotion
    result: SampleResult | None  # None for a streamed run (`streamed`)
    method: str
    source: str
    target: str
    classes: tuple[str, ...]
    seed: int
    segment_length: int
    overlap: int
    guidance_scale: float | str
    lam: float
    wall_time: float
    timeline: tuple[tuple[str, int], ...] | None = None  # (class, segment) waypoints, when not source -> target
    continued_from: str | None = None  # the clip whose last `known_frames` frames start the motion
    known_frames: int = 0
    streamed: StreamedRun | None = None
    trust_region: float | None = None  # M-DPA's (exact solver) radius around the ramp; None: none
    stitching: str = DEFAULT_STITCHING  # how the segments' predictions were joined (`dpa_guidance.stitching`)
    continuation_blend_frames: int = 0  # generated frames after the clip that its final residual fades into
    profile: str | None = None  # the requested pace of ``calibrated`` (`dpa_guidance.pace`): a name or "0.0,...,1.0"

    @property
    def weights(self) -> torch.Tensor:
        """(steps, K) the mixing weights of every segment at every step (of its window, when streamed)."""
        return self.streamed.weights if self.result is None else self.result.weights[:, 0]

    @property
    def num_segments(self) -> int:
        """K."""
        return self.weights.shape[-1]

    def frame_segments(self) -> np.ndarray:
        """(T,) the 0-based segment that holds each frame first (an overlap frame: the earlier segment)."""
        hop = self.segment_length - self.overlap
        frames = np.arange(self.motion.num_frames)
        return np.minimum(np.maximum(frames - self.overlap, 0) // hop, self.num_segments - 1)

    def frame_weights(self) -> np.ndarray:
        """(T,) the final step's mixing weight each frame carries, stitched like the predictions.

        Under ``"copy"`` an overlap frame carries the earlier segment's weight; under ``"crossfade"`` the blend of
        both segments' weights with the stitching's window (`dpa_guidance.stitching.overlap_add`).
        """
        K, L = self.num_segments, self.segment_length
        per_frame = self.weights[-1].to(torch.float64).reshape(1, K, 1).expand(1, K, L)
        return overlap_add(per_frame, self.overlap, self.stitching)[0].to(torch.float32).numpy()

    def records(self) -> dict[str, object]:
        """The per-step records and settings saved beside the motion in a ``.npz``.

        A streamed run has its segments' weights but no energy, overlap cost or objective: those are per window.
        """
        result, streamed = self.result, self.streamed
        if result is None:
            run = {"timesteps": streamed.timesteps, "window_segments": streamed.window_segments,
                   "commit_segments": streamed.commit_segments}
        else:
            run = {"energy": result.energy[:, 0], "overlap_cost": result.overlap_cost[:, 0],
                   "objective": result.objective[:, 0], "timesteps": result.timesteps}
        return {
            "weights": self.weights, **run, "class_names": np.array(self.classes),
            "source": self.source, "target": self.target, "method": self.method, "seed": self.seed,
            "segment_length": self.segment_length, "overlap": self.overlap, "guidance_scale": str(self.guidance_scale),
            "lam": self.lam, "frame_weights": self.frame_weights(), "known_frames": self.known_frames,
            "stitching": self.stitching,
            **({} if self.method != "mdpa" else {"trust_region": str(self.trust_region or "none")}),
            **({} if self.profile is None else {"profile": self.profile}),
            **({} if self.timeline is None else {"timeline": format_timeline(self.timeline)}),
            **({} if self.continued_from is None else {"continued_from": self.continued_from,
                                                       "continuation_blend_frames": self.continuation_blend_frames}),
        }  # fmt: skip


def timeline_arg(text: str, num_segments: int | None = None) -> list[tuple[str, int]]:
    """``--timeline`` as waypoints (`dpa_edge.timelines.parse_timeline`); a UsageError if it is malformed.

    ``CLASS,CLASS,...`` is spaced over `num_segments` (``--segments``; None: `DEFAULT_SEGMENTS`).

    Only the syntax is checked here: class names by `class_id`, the indices by `resolve_segments`.
    """
    try:
        return parse_timeline(text, DEFAULT_SEGMENTS if num_segments is None else num_segments)
    except ValueError as error:
        raise UsageError(f"--timeline {error}") from None


def resolve_segments(source: str | None, target: str | None, timeline: Sequence[tuple[str, int]] | None,
                     num_segments: int | None) -> int:
    """K: ``num_segments`` (default `DEFAULT_SEGMENTS`) for source -> target, a timeline's last index + 1.

    Raises:
        UsageError: for both or neither of the pair and the timeline, a timeline whose indices are not
            0 = s_0 < s_1 < ..., or a ``num_segments`` that disagrees with the timeline.
    """
    if timeline is not None and (source is not None or target is not None):
        raise UsageError("--timeline replaces --source and --target: give either the pair or the timeline")
    if timeline is None:
        if source is None or target is None:
            raise UsageError(f"give --source and --target, or --timeline (e.g. {TIMELINE_EXAMPLE})")
        return DEFAULT_SEGMENTS if num_segments is None else num_segments
    indices = [index for _, index in timeline]
    try:  # with K = max + 1 every index is in range, so the core names what is wrong with their order
        check_timeline_indices(indices, max(indices) + 1)
    except (TypeError, ValueError) as error:
        raise UsageError(f"--timeline {format_timeline(timeline)!r}: {error}") from None
    last = indices[-1]
    if num_segments is not None and num_segments != last + 1:
        raise UsageError(f"--timeline ends at segment {last}, so --segments must be {last + 1} (or left out), "
                         f"got {num_segments}")
    return last + 1


def generate_transition(
    motion_model: PretrainedModel,
    source: str | None,
    target: str | None,
    method: str = "mdpa",
    num_segments: int | None = None,
    num_inference_steps: int = DEFAULT_STEPS,
    seed: int = 0,
    guidance_scale: float | str = DEFAULT_GUIDANCE_SCALE,
    lam: float | None = None,
    progress: bool = True,
    timeline: Sequence[tuple[str, int]] | None = None,
    continue_from: Clip | str | Path | None = None,
    stitching: str = DEFAULT_STITCHING,
    window_segments: int | None = None,
    commit_segments: int | None = None,
    trust_region: float | None = None,
    profile: Profile | None = None,
    compiled: bool = False,
    dtype: torch.dtype | None = None,
) -> Transition:
    """Sample one transition with EDGE's sampler and the given mixing method (`dpa_edge.pipeline`'s pipeline).

    Args:
        motion_model: from `load_motion_model`.
        source: the class the motion starts in (None with `timeline`).
        target: the class it ends in (None with `timeline`).
        method: one of `METHODS`.
        num_segments: K >= 2 segments of the model's length, overlapping by half; None: `DEFAULT_SEGMENTS`,
            or with `timeline` its last index + 1 (the only number allowed with it).
        num_inference_steps: DDIM steps >= 1.
        seed: seeds the initial and per-step noise (same seed, same noise for every method).
        guidance_scale: CFG weight (or ``"edge_ramp"``).
        lam: weight of the overlap cost; ``None`` keeps the evaluation's (`dpa_edge.methods.DEFAULT_MDPA`).
        progress: show a progress bar.
        timeline: instead of `source` and `target`, ``[(class, segment), ...]`` waypoints with segments
            0 = s_0 < s_1 < ... (`dpa_guidance.timeline`); the motion passes through every class in turn.
        continue_from: a clip (or its file, `dpa_edge.continuation.read_clip`) to continue: its last frames
            (up to one segment) are known frames, and the motion starts with them on the clip's root path; the
            final residual of the known frames fades into the next ``overlap`` frames (recorded as
            ``continuation_blend_frames``; `dpa_edge.continuation.clip_known_frames`).
        stitching: how the segments' predictions join (`dpa_guidance.stitching`): ``"crossfade"`` (default, no
            jolt at the seams), ``"average"`` or ``"copy"`` (EDGE's: segment k's tail overwrites k+1's head).
        window_segments: stream the sequence (`LongRangeSampler.stream`) with windows of this many segments
            (>= 2); None samples all K segments together. A window of K or more segments is the unstreamed run.
        commit_segments: segments committed per window when streaming, 1 .. window_segments - 1; None: W - 1
            (`dpa_guidance.sampling.default_commit`: one segment of look-ahead, the fastest).
        trust_region: M-DPA's radius around the ramp (`make_guidance`); None keeps the evaluation's (0.2). Over
            many segments, and in a streamed window without a pin, only a radius keeps the weights on the ramp.
        profile: the pace of ``method="calibrated"`` (`PACE_METHODS`): a progress profile of
            `dpa_guidance.pace.PROFILES` or values from 0 to 1 (None: ``"linear"``), read through the model folder's
            calibration (`dpa_edge.calibration.calibrated_pace`); refused for the other methods.
        compiled: sample with the model compiled (`dpa_edge.compile.compile_model`: once per process).
        dtype: autocast the model's calls to it (`dpa_edge.compile.resolve_dtype`); None: float32.

    Raises:
        UsageError: a profile without ``"calibrated"``, ``"calibrated"`` along a timeline of more than two classes,
            a model folder without calibration (the message says how to make one) or a pair it cannot pace.
    """
    from dpa_edge.pipeline import MotionTransitionPipeline  # the pipeline builds on this module

    pipeline = MotionTransitionPipeline.from_motion_model(motion_model)
    pipeline.set_progress_bar_config(disable=not progress)
    if compiled:
        from dpa_edge.compile import compile_model

        pipeline.model = compile_model(pipeline.model)
    pipeline.autocast_dtype = dtype
    guidance, options = method, dict(guidance_scale=guidance_scale, lam=lam, stitching=stitching,
                                     trust_region=trust_region)  # fmt: skip
    if method in PACE_METHODS:
        pace = _calibrated_pace(motion_model, source, target, timeline, profile, guidance_scale)
        guidance = make_guidance(method, guidance_scale, stitching=stitching, lam=lam, pace=pace)
        options = dict.fromkeys(options)  # the guider holds them
    elif profile is not None:
        raise UsageError(f"--profile sets the pace of --method {PACE_METHODS[0]}, not of --method {method}")
    transition = pipeline(source, target, num_segments, guidance, num_inference_steps,
                          torch.Generator().manual_seed(seed), timeline, continue_from, **options,
                          window_segments=window_segments, commit_segments=commit_segments).transition
    if method in PACE_METHODS:
        shown = DEFAULT_PROFILE if profile is None else profile
        transition = replace(transition, profile=shown if isinstance(shown, str) else ",".join(map(str, shown)))
    return transition


def _calibrated_pace(motion_model: PretrainedModel, source: str | None, target: str | None,
                     timeline: Sequence[tuple[str, int]] | None, profile: Profile | None,
                     guidance_scale: float | str) -> CalibratedSchedule:  # fmt: skip
    """The calibrated schedule of the transition's pair (`dpa_edge.calibration.calibrated_pace`), as UsageErrors."""
    resolve_segments(source, target, timeline, None)  # the pair or the timeline, not both or neither
    if timeline is not None:
        if len(timeline) != 2:
            raise UsageError(f"--method {PACE_METHODS[0]} paces one pair: give --source and --target, or a timeline "
                             f"of two classes, not {format_timeline(timeline)}")
        source, target = timeline[0][0], timeline[-1][0]
    class_id(motion_model, source)  # an unknown name: the model's list
    class_id(motion_model, target)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            pace = calibrated_pace(motion_model, source, target, DEFAULT_PROFILE if profile is None else profile,
                                   guidance_scale)  # fmt: skip
    except (OSError, ValueError) as error:
        raise UsageError(str(error)) from None
    for warning in caught:  # another guidance scale than the calibration's: said, not refused
        print(f"dpa-motion: warning: {warning.message}", file=sys.stderr)
    return pace


def _streamed(committed: Sequence[StreamedSegment], window_segments: int, commit_segments: int,
              timesteps: torch.Tensor) -> tuple[torch.Tensor, StreamedRun]:
    """(K, L, F) segments of the first sequence and its `StreamedRun`, from the stream's committed segments."""
    segments = torch.stack([s.segment[0] for s in committed])
    weights = torch.stack([s.weights[:, 0] for s in committed], dim=-1)
    return segments, StreamedRun(window_segments, commit_segments, weights, timesteps.clone())


def _check_stream(window_segments: int | None, commit_segments: int | None, continuing: bool) -> None:
    """UsageErrors for a window under 2 segments, a commit count outside 1 .. W - 1, or streaming a continuation."""
    if window_segments is None:
        return
    if window_segments < 2:
        raise UsageError(f"--stream must be at least 2 segments per window, got {window_segments}")
    if commit_segments is not None and not 1 <= commit_segments <= window_segments - 1:
        raise UsageError(f"--commit must be between 1 and --stream - 1 = {window_segments - 1}, got {commit_segments}")
    if continuing:
        raise UsageError("--stream cannot continue a clip (--continue-from): give one or the other")


def _check_counts(num_segments: int, num_inference_steps: int) -> None:
    """UsageErrors for fewer than 2 segments or fewer than 1 step."""
    if num_segments < 2:
        raise UsageError(f"--segments must be at least 2 (the source and the target segment), got {num_segments}")
    if num_inference_steps < 1:
        raise UsageError(f"--steps must be at least 1, got {num_inference_steps}")


def _panel(transition: Transition) -> Panel:
    """The render panel of a transition."""
    from dpa_edge.render import Panel

    return Panel(METHOD_TITLES.get(transition.method, transition.method), transition.motion.joints.numpy(),
                 transition.frame_weights(), transition.frame_segments(), transition.num_segments)  # fmt: skip


def write_video_of(path: str | Path, transitions: Sequence[Transition], progress: bool = True) -> Path:
    """Render the transitions side by side into a video; ``.mp4`` falls back to ``.gif`` (said on stderr)."""
    from dpa_edge.render import render_frames

    path = Path(path)
    if path.suffix.lower() == ".mp4" and not mp4_available():
        path = path.with_suffix(".gif")
        print(f"MP4 needs imageio-ffmpeg (pip install imageio-ffmpeg): writing a GIF instead, {path}", file=sys.stderr)
    frames, fps = render_frames([_panel(t) for t in transitions], fps=transitions[0].motion.fps, progress=progress)
    return write_video(path, frames, fps)


def write_transition(path: str | Path, transition: Transition, progress: bool = True) -> Path:
    """Save a transition in the format of the path's extension (`SUPPORTED_EXTENSIONS`)."""
    if check_extension(path) in MOTION_EXTENSIONS + GLTF_EXTENSIONS:
        return write_motion(path, transition.motion, transition.records())
    return write_video_of(path, [transition], progress)


# ---------------------------------------------------------------------------------------------- commands


def _cmd_classes(args: argparse.Namespace) -> int:
    """Print the model's class names, one per line."""
    print("\n".join(load_motion_model(args.model).classes))
    return 0


def _cmd_transition(args: argparse.Namespace) -> int:
    """Sample one transition and save it to ``--out``."""
    out = Path(args.out)
    try:
        check_extension(out)
    except ValueError as error:
        raise UsageError(str(error)) from None
    try:  # refuse an unknown method, profile, layout or clip before loading anything
        _check_method_name(args.method, TRANSITION_METHODS)
        profile = None if args.profile is None else parse_profile(args.profile)
    except ValueError as error:
        raise UsageError(str(error)) from None
    if profile is not None and args.method not in PACE_METHODS:
        raise UsageError(f"--profile sets the pace of --method {PACE_METHODS[0]}, not of --method {args.method}")
    timeline = None if args.timeline is None else timeline_arg(args.timeline, args.segments)
    _check_counts(resolve_segments(args.source, args.target, timeline, args.segments), args.steps)
    _check_stream(args.stream, args.commit, args.continue_from is not None)
    try:  # a missing, unsupported or malformed clip (MotionFileError): the message names the file
        clip = None if args.continue_from is None else read_clip(args.continue_from)
    except (OSError, ValueError) as error:
        raise UsageError(str(error)) from None
    dtype = speed_dtype(args.dtype)
    motion_model = load_motion_model(args.model)
    transition = generate_transition(
        motion_model, args.source, args.target, args.method, args.segments, args.steps, args.seed,
        args.guidance_scale, args.lam, progress=not args.quiet, timeline=timeline, continue_from=clip,
        stitching=args.stitching, window_segments=args.stream, commit_segments=args.commit,
        trust_region=args.trust_region, profile=profile, compiled=args.compile, dtype=dtype,
    )  # fmt: skip
    written = write_transition(out, transition, progress=not args.quiet)
    if not args.quiet:
        layout = (f"{transition.source} -> {transition.target}" if transition.timeline is None
                  else format_timeline(transition.timeline))
        continued = f", the first {transition.known_frames} from {transition.continued_from}" if clip else ""
        streamed = f", streamed in windows of {args.stream} segments" if args.stream else ""
        print(f"wrote {written} ({transition.motion.num_frames} frames{continued}{streamed}, {transition.method}, "
              f"{layout}, {transition.wall_time:.1f} s sampling)")  # fmt: skip
    return 0


def speed_dtype(name: str, device: str = "cpu") -> torch.dtype | None:
    """``--dtype``'s autocast dtype on `device` (`dpa_edge.compile.resolve_dtype`), its refusal a `UsageError`."""
    from dpa_edge.compile import UnsupportedDtype, resolve_dtype

    try:
        return resolve_dtype(name, device)
    except UnsupportedDtype as error:
        raise UsageError(str(error)) from None


def _cmd_calibrate(args: argparse.Namespace) -> int:
    """Measure the model's response per class pair (`dpa_edge.calibration.calibrate_model`) and save it."""
    from dpa_edge.classifier import DEFAULT_CLASSIFIER_DIR, load_classifier

    out = calibration_path(DEFAULT_MODEL_DIR if args.model is None else args.model) if args.out is None \
        else Path(args.out)  # fmt: skip
    if not out.parent.is_dir():
        raise UsageError(f"--out {str(out)!r}: the folder {str(out.parent)!r} does not exist")
    if args.samples < 1 or args.steps < 1:
        raise UsageError(f"--samples and --steps must be at least 1, got {args.samples} and {args.steps}")
    motion_model = load_motion_model(args.model)
    classes = None if args.classes is None else [name.strip() for name in args.classes.split(",")]
    for name in classes or ():
        class_id(motion_model, name)
    if classes is not None and len(set(classes)) < 2:
        raise UsageError(f"--classes needs at least 2 different classes, got {args.classes!r}")
    shipped = load_classifier(DEFAULT_CLASSIFIER_DIR) if args.classifier is None else None
    if shipped is not None and set(classes or motion_model.classes) <= set(shipped.classes):
        classifier, folder = shipped, DEFAULT_CLASSIFIER_DIR
    elif args.classifier is None:  # compare's instrument for the model: trained on its own data, cached
        from dpa_edge.eval_inputs import model_instrument

        try:
            instrument = model_instrument(motion_model, args.aist_dir, args.amass_dir, args.humanml3d_index,
                                          report=None if args.quiet else print)
        except (ValueError, OSError) as error:
            raise UsageError(str(error)) from None
        classifier, folder = instrument.classifier, instrument.folder or DEFAULT_CLASSIFIER_DIR
    else:
        folder = args.classifier
        if not (Path(folder) / "config.json").is_file():
            raise UsageError(f"--classifier {str(folder)!r} holds no classifier (no config.json); the shipped "
                             f"instrument is {DEFAULT_CLASSIFIER_DIR}")
        try:
            classifier = load_classifier(folder)
        except Exception as error:  # a corrupt folder fails in many ways (JSON, safetensors, shapes): name it
            raise UsageError(f"cannot load the classifier in {str(folder)!r}: {error}") from error
    command = "dpa-motion " + " ".join(sys.argv[1:]) if Path(sys.argv[0]).name == "dpa-motion" else None
    try:
        calibration = calibrate_model(motion_model, classifier, folder, args.grid, args.samples, args.seed, args.steps,
                                      classes=classes, command=command, say=None if args.quiet else print)
    except ValueError as error:
        raise UsageError(str(error)) from None
    calibration.save(out)
    if not args.quiet:
        cost = calibration.metadata["cost"]
        print(f"wrote {out} ({len(calibration.pairs)} pairs x {len(calibration.weights)} weights x {args.samples} "
              f"samples, {cost['wall_time_s']:.0f} s on {cost['device']} with {cost['torch_threads']} threads)")
    return 0


def _grid(text: str) -> tuple[float, ...]:
    """Parse ``--grid``: comma-separated weights from 0 to 1, increasing."""
    from dpa_guidance.pace import check_response_grid

    try:
        return check_response_grid(float(value) for value in text.split(","))
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error).replace("could not convert string to float", "not a number")) \
            from None  # fmt: skip


def _cmd_demo(args: argparse.Namespace) -> int:
    """The demo (`run_demo`)."""
    run_demo(Path(args.out), quick=args.quick, model=args.model, seed=args.seed, quiet=args.quiet)
    return 0


# ---------------------------------------------------------------------------------------------- demo

DEMO_SOURCE, DEMO_TARGET = "everyday", "dance"
DEMO_METHODS = ("mdpa", "sine")
DEMO_SETTINGS = {False: (DEFAULT_SEGMENTS, DEFAULT_STEPS), True: (3, 10)}
"""(segments, steps) of the full demo and of ``--quick``."""


def _demo_classes(classes: Sequence[str]) -> tuple[str, str]:
    """The demo's source and target: everyday -> dance, or the model's first and last class without them."""
    source = DEMO_SOURCE if DEMO_SOURCE in classes else classes[0]
    target = DEMO_TARGET if DEMO_TARGET in classes else next(c for c in reversed(classes) if c != source)
    return source, target


def _seam_jump(transition: Transition) -> float | None:
    """Mean joint-velocity jump (m/s^2) at the segment seams, from `dpa_edge.evaluate` (None if unavailable)."""
    try:
        from dpa_edge.protocol import seam_frames, velocity_jumps
    except ImportError:
        return None
    jumps = velocity_jumps(transition.motion.joints.numpy(), transition.motion.fps)
    seams = seam_frames(transition.num_segments, transition.segment_length, transition.overlap)
    return float(np.mean([jumps[b - 2] for b in seams if 2 <= b < len(jumps) + 2]))


def summary_table(transitions: dict[str, Transition]) -> str:
    """The demo's table: final control energy, final overlap cost, objective summed over steps, seam jump, time."""
    header = ["method", "energy (last step)", "overlap cost (last step)", "objective (sum)", "seam jump m/s^2",
              "sampling s"]  # fmt: skip
    rows = []
    for transition in transitions.values():
        result = transition.result
        seam = _seam_jump(transition)
        rows.append([METHOD_TITLES[transition.method], f"{float(result.energy[-1, 0]):.4g}",
                     f"{float(result.overlap_cost[-1, 0]):.4g}", f"{float(result.objective[:, 0].sum()):.4g}",
                     "n/a" if seam is None else f"{seam:.3g}", f"{transition.wall_time:.1f}"])  # fmt: skip
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]
    lines = ["  ".join(cell.rjust(w) if i else cell.ljust(w) for i, (cell, w) in enumerate(zip(row, widths)))
             for row in [header, *rows]]  # fmt: skip
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def run_demo(out: Path, quick: bool = False, model: str | Path | None = None, seed: int = 0,
             quiet: bool = False) -> dict[str, Path]:  # fmt: skip
    """Everyday -> dance with M-DPA and with Sine (same seed, sampler and stitching): files, plots, table.

    Writes into `out`: the side-by-side video (MP4, or GIF without imageio-ffmpeg), the frame strip, the
    weight-trajectory, control-energy and seam (joint acceleration along the sequence) plots, a page that plays
    both in a browser (``view.html``), and ``.npz`` / ``.bvh`` / ``.pkl`` motions per method.

    Returns:
        What was written, by short name.
    """
    from dpa_edge.protocol import acceleration_profile, seam_frames
    from dpa_edge.render import plot_energy, plot_weights, save_frame_strip
    from dpa_edge.report import plot_seam_profile
    from dpa_edge.viewer import write_viewer

    start = time.perf_counter()
    motion_model = load_motion_model(model)
    source, target = _demo_classes(motion_model.classes)
    segments, steps = DEMO_SETTINGS[quick]
    say = (lambda *a: None) if quiet else print
    say(f"demo: {source} -> {target}, {segments} segments, {steps} steps, seed {seed}, model {motion_model.directory}")
    transitions = {}
    for method in DEMO_METHODS:
        say(f"{METHOD_TITLES[method]}:")
        transitions[method] = generate_transition(motion_model, source, target, method, segments, steps, seed,
                                                  progress=not quiet)  # fmt: skip
    files: dict[str, Path] = {}
    for method, transition in transitions.items():
        for extension in MOTION_EXTENSIONS:
            name = f"{source}_to_{target}_{method}{extension}"
            files[name] = write_transition(out / name, transition)
    titles = {METHOD_TITLES[m]: t for m, t in transitions.items()}
    files["video"] = write_video_of(out / "transition.mp4", list(transitions.values()), progress=not quiet)
    files["frame strip"] = save_frame_strip(out / "frame_strip.png", [_panel(t) for t in transitions.values()])
    files["weights plot"] = plot_weights(out / "weights.png", {n: t.result.weights[:, 0] for n, t in titles.items()})
    files["energy plot"] = plot_energy(out / "energy.png", {n: t.result.energy[:, 0] for n, t in titles.items()})
    first = next(iter(transitions.values()))
    seams = seam_frames(first.num_segments, first.segment_length, first.overlap)
    profiles = {n: acceleration_profile(t.motion.joints.numpy()[None], first.motion.fps) for n, t in titles.items()}
    files["seam plot"] = plot_seam_profile(profiles, seams, first.motion.fps, out / "seams.png")
    files["viewer"] = write_viewer([files[f"{source}_to_{target}_{m}.npz"] for m in transitions], out / "view.html",
                                   titles=list(titles))
    print(summary_table(transitions))
    print(f"\nfiles in {out.resolve()}:")
    print("\n".join(f"  {path.name}" for path in files.values()))
    print(f"open {files['viewer'].resolve()} in a browser to play both")
    say(f"demo finished in {time.perf_counter() - start:.0f} s")
    return files


def _delegate(command: str, argv: Sequence[str]) -> int:
    """Run a subcommand whose parser and main live in another module, imported now."""
    module_name = DELEGATED[command]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        if error.name == module_name:
            missing = f"`dpa-motion {command}` is not available in this installation ({module_name} is missing)"
            raise UsageError(missing) from None
        raise UsageError(
            f"`dpa-motion {command}` needs the package {error.name!r}: pip install 'dpa-guidance[motion]'"
        ) from error
    return int(module.main(list(argv)) or 0)


def _guidance_scale(text: str) -> float | str:
    """Parse ``--guidance-scale``: a number, or ``edge_ramp``."""
    if text == "edge_ramp":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number or 'edge_ramp', got {text!r}") from None


def _finite_float(text: str) -> float:
    """Parse a number, refusing NaN and infinities (which ``float`` accepts)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def _cmd_view(args: argparse.Namespace) -> int:
    """Write the HTML page that plays the ``FILE.npz`` motions side by side (`dpa_edge.viewer`) to ``--out``."""
    from dpa_edge.viewer import write_viewer

    if not args.files:
        raise UsageError("give at least one motion to view: dpa-motion view FILE.npz [FILE.npz ...] --out view.html")
    try:
        written = write_viewer(args.files, args.out, titles=args.title)
    except (FileNotFoundError, ValueError) as error:
        raise UsageError(str(error)) from None
    if not args.quiet:
        print(f"wrote {written} ({len(args.files)} motion{'s' if len(args.files) > 1 else ''}, "
              f"{written.stat().st_size / 1e3:.0f} kB; open it in a browser)")  # fmt: skip
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ``dpa-motion`` argument parser."""
    parser = argparse.ArgumentParser(prog=PROG, description=DESCRIPTION)
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    classes = commands.add_parser("classes", help=COMMAND_HELP["classes"])
    add_model_option(classes)
    classes.set_defaults(run=_cmd_classes)

    transition = commands.add_parser("transition", help=COMMAND_HELP["transition"])
    transition.add_argument("--source", help="class the motion starts in")
    transition.add_argument("--target", help="class the motion ends in")
    transition.add_argument("--timeline", help=f"instead of --source/--target, classes at segments: CLASS:SEGMENT,... "
                                               f"from segment 0, increasing (e.g. {TIMELINE_EXAMPLE}), or "
                                               "CLASS,CLASS,... evenly spaced over --segments")
    transition.add_argument("--segments", type=int, help=f"segments K (default {DEFAULT_SEGMENTS}; with --timeline "
                                                         "its last segment + 1)")
    transition.add_argument("--continue-from", metavar="CLIP",
                            help=f"continue this motion ({', '.join(CLIP_EXTENSIONS)}): the output starts with its "
                                 "last frames")  # fmt: skip
    transition.add_argument("--method", default="mdpa",
                            help=f"one of {', '.join(TRANSITION_METHODS)} (default %(default)s; calibrated: the pace "
                                 "of --profile, from the model's calibration.json)")
    transition.add_argument("--profile", metavar="P",
                            help=f"with --method calibrated: the perceived progress over the segments, "
                                 f"{' or '.join(PROFILES)} (default {DEFAULT_PROFILE}) or values from 0 to 1, "
                                 "non-decreasing (e.g. 0,0.1,0.5,0.9,1)")
    transition.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="denoising steps (default %(default)s)")
    add_seed_option(transition)
    transition.add_argument("--guidance-scale", type=_guidance_scale, default=DEFAULT_GUIDANCE_SCALE,
                            help="CFG weight, or edge_ramp (default %(default)s)")  # fmt: skip
    transition.add_argument("--lam", type=float, help="weight of the overlap cost (default: the evaluation's)")
    transition.add_argument("--trust-region", type=_finite_float, metavar="R",
                            help="M-DPA's radius around the ramp (default: the evaluation's, 0.2; <= 0: none); "
                                 "0.2 keeps long or streamed transitions ramp-like")
    transition.add_argument("--stitching", choices=STITCHINGS, default=DEFAULT_STITCHING,
                            help="how the segments' predictions join on their overlaps (default %(default)s: no jolt "
                                 "at the seams; copy: EDGE's, segment k's tail overwrites k+1's head; average)")
    transition.add_argument("--stream", type=int, metavar="W",
                            help="generate window by window, W segments at a time (memory and time per segment of "
                                 "one window, for long sequences); the output has no per-step energy records")
    transition.add_argument("--commit", type=int, metavar="C",
                            help="with --stream: segments kept per window, 1 .. W - 1 (default W - 1: one segment "
                                 "of look-ahead, the fastest; smaller looks further ahead and costs W / C)")
    add_model_option(transition)
    add_speed_options(transition)
    add_quiet_option(transition)
    transition.add_argument("--out", required=True, help=f"output file: {', '.join(SUPPORTED_EXTENSIONS)}")
    transition.set_defaults(run=_cmd_transition)

    calibrate = commands.add_parser("calibrate", help=COMMAND_HELP["calibrate"])
    add_model_option(calibrate)
    calibrate.add_argument("--out", type=Path, help="the file to write (default: calibration.json in the model "
                                                    "folder, where --method calibrated reads it)")
    calibrate.add_argument("--grid", type=_grid, default=DEFAULT_GRID, metavar="W,W,...",
                           help="the fixed weights, from 0 to 1, increasing (default "
                                f"{','.join(f'{w:g}' for w in DEFAULT_GRID)})")
    calibrate.add_argument("--samples", type=int, default=DEFAULT_SAMPLES,
                           help="segments per pair and weight (default %(default)s)")
    calibrate.add_argument("--steps", type=int, default=DEFAULT_STEPS,
                           help="denoising steps (default %(default)s, as transition's)")
    calibrate.add_argument("--classes", metavar="CLASS,CLASS,...",
                           help="calibrate the ordered pairs of these classes only (default: all the model's)")
    calibrate.add_argument("--classifier", type=Path, metavar="DIR",
                           help="the instrument (default: the shipped full-window classifier, "
                                "dpa_edge/pretrained/classifier, where it knows the classes, else compare's for the "
                                "model: cached in its folder, trained there on its own data if missing)")
    add_data_options(calibrate)
    add_seed_option(calibrate)
    add_quiet_option(calibrate)
    calibrate.set_defaults(run=_cmd_calibrate)

    for command in DELEGATED:
        commands.add_parser(command, add_help=False, help=COMMAND_HELP[command])

    demo = commands.add_parser("demo", help=COMMAND_HELP["demo"])
    demo.add_argument("--out", default="demo_output", help="output directory (default %(default)s)")
    demo.add_argument("--quick", action="store_true", help="fewer steps and segments (for CI)")
    add_model_option(demo)
    add_seed_option(demo)
    add_quiet_option(demo, "no progress bars (the table and the list of files are still printed)")
    demo.set_defaults(run=_cmd_demo)

    view = commands.add_parser("view", help=COMMAND_HELP["view"])
    view.add_argument("files", nargs="*", metavar="FILE", help="motions written by `dpa-motion transition` (.npz)")
    view.add_argument("--out", required=True, help="the page to write (.html; no network needed to open it)")
    view.add_argument("--title", action="append", help="a motion's headline, once per FILE in order "
                                                       "(default: its method)")  # fmt: skip
    view.add_argument("--quiet", action="store_true", help="no message")
    view.set_defaults(run=_cmd_view)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``dpa-motion`` with `argv` (default ``sys.argv[1:]``) and return the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] in DELEGATED:
            return _delegate(argv[0], argv[1:])
        args = build_parser().parse_args(argv)
        return args.run(args)
    except SystemExit as exit_:  # argparse: --help, or a malformed option (its message is printed already)
        return exit_.code if isinstance(exit_.code, int) else 1
    except (UsageError, ValueError, OSError) as error:
        print(f"dpa-motion: error: {error}", file=sys.stderr)
        return 2 if isinstance(error, UsageError) else 1
    except KeyboardInterrupt:
        print("dpa-motion: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
