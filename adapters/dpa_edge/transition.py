"""The transition entry point: one sampled transition and its record, what the CLI and the pipeline both call.

`sample_transition` runs EDGE's long-form sampler (`dpa_edge.generation.sampler.edge_sampling_preset`) on a loaded
model folder with the mixing weights of one method; `generate_transition` is its form with a seed and a method name
(the calibrated pace included); `Transition` is the result with the records saved beside the motion. Mistakes a
person can make (an unknown class or method, a malformed timeline, fewer than 2 segments, 0 steps, a window under
2 segments, a pace for a model without calibration) are `UsageError`s naming the valid choices.
"""

from __future__ import annotations

import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from diffusers import SchedulerMixin

from dpa_edge.checks import UsageError
from dpa_edge.evaluation.calibration import calibrated_pace
from dpa_edge.generation.continuation import Clip, clip_features, clip_known_frames, continue_clip, read_clip
from dpa_edge.generation.methods import DEFAULT_GUIDANCE_SCALE, METHODS, PACE_METHODS, make_guidance
from dpa_edge.generation.methods import check_method as _check_method_name
from dpa_edge.generation.preset import SamplingPreset, edge_scheduler
from dpa_edge.generation.sampler import DEFAULT_STITCHING, edge_sampling_preset, null_condition
from dpa_edge.generation.waypoints import TIMELINE_EXAMPLE, format_timeline, parse_timeline
from dpa_edge.model.assembly import AssembledMotion, assemble_motion
from dpa_edge.model.compile import compile_model
from dpa_edge.model.pretrained import PretrainedModel, load_motion_model
from dpa_edge.model.representation import num_joints_from_features
from dpa_guidance import SampleResult, StreamedSegment
from dpa_guidance.conversions import resolve_prediction_type
from dpa_guidance.guidance import ControlEnergyGuidance, ScheduleGuidance, TransitionGuidance
from dpa_guidance.pace import DEFAULT_PROFILE, CalibratedSchedule, Profile
from dpa_guidance.sampling import default_commit
from dpa_guidance.stitching import overlap_add
from dpa_guidance.timeline import check_timeline_indices

__all__ = [
    "DEFAULT_SEGMENTS",
    "DEFAULT_STEPS",
    "MethodKnobs",
    "TRANSITION_METHODS",
    "StreamedRun",
    "Transition",
    "UsageError",
    "check_counts",
    "check_method",
    "check_stream",
    "class_id",
    "generate_transition",
    "load_motion_model",
    "resolve_segments",
    "sample_transition",
    "sampling_preset",
    "timeline_arg",
]

DEFAULT_SEGMENTS, DEFAULT_STEPS = 6, 50
TRANSITION_METHODS = METHODS + PACE_METHODS
"""The methods of ``dpa-motion transition``: `METHODS` and the calibrated schedule of a pace."""


def class_id(motion_model: PretrainedModel, name: str) -> int:
    """The model's id of class `name` (a UsageError listing the valid names if unknown)."""
    if name not in motion_model.classes:
        raise UsageError(f"unknown class {name!r}; the model's classes are: {', '.join(motion_model.classes)}")
    return motion_model.classes.index(name)


def check_method(method: str) -> str:
    """`method` if it is one of `METHODS` (`dpa_edge.generation.methods.check_method`), else a UsageError."""
    try:
        return _check_method_name(method)
    except ValueError as error:
        raise UsageError(str(error)) from None


@dataclass(frozen=True)
class MethodKnobs:
    """The knobs of a named method (`make_guidance`); None keeps the method's default."""

    guidance_scale: float | str | None = None  # CFG weight (or ``"edge_ramp"``); None: `DEFAULT_GUIDANCE_SCALE`
    lam: float | None = None
    stitching: str | None = None  # None: `DEFAULT_STITCHING`
    trust_region: float | None = None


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
    """``--timeline`` as waypoints (`dpa_edge.generation.waypoints.parse_timeline`); a UsageError if it is malformed.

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
    """Sample one transition with EDGE's sampler and the given mixing method (`sample_transition`).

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
        lam: weight of the overlap cost; ``None`` keeps the evaluation's (`dpa_edge.generation.methods.DEFAULT_MDPA`).
        progress: show a progress bar.
        timeline: instead of `source` and `target`, ``[(class, segment), ...]`` waypoints with segments
            0 = s_0 < s_1 < ... (`dpa_guidance.timeline`); the motion passes through every class in turn.
        continue_from: a clip (or its file, `dpa_edge.generation.continuation.read_clip`) to continue: its last frames
            (up to one segment) are known frames, and the motion starts with them on the clip's root path; the
            final residual of the known frames fades into the next ``overlap`` frames (recorded as
            ``continuation_blend_frames``; `dpa_edge.generation.continuation.clip_known_frames`).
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
            calibration (`dpa_edge.evaluation.calibration.calibrated_pace`); refused for the other methods.
        compiled: sample with the model compiled (`dpa_edge.model.compile.compile_model`: once per process).
        dtype: autocast the model's calls to it (`dpa_edge.model.compile.resolve_dtype`); None: float32.

    Raises:
        UsageError: a profile without ``"calibrated"``, ``"calibrated"`` along a timeline of more than two classes,
            a model folder without calibration (the message says how to make one) or a pair it cannot pace.
    """
    guidance, knobs = method, MethodKnobs(guidance_scale, lam, stitching, trust_region)
    if method in PACE_METHODS:
        pace = _calibrated_pace(motion_model, source, target, timeline, profile, guidance_scale)
        guidance = make_guidance(method, guidance_scale, stitching=stitching, lam=lam, pace=pace)
        knobs = MethodKnobs()  # the guider holds them
    elif profile is not None:
        raise UsageError(f"--profile sets the pace of --method {PACE_METHODS[0]}, not of --method {method}")
    if compiled:
        motion_model = replace(motion_model, model=compile_model(motion_model.model))
    transition = sample_transition(motion_model, edge_scheduler(), source, target, num_segments, guidance,
                                   num_inference_steps, torch.Generator().manual_seed(seed), timeline, continue_from,
                                   knobs=knobs, window_segments=window_segments, commit_segments=commit_segments,
                                   dtype=dtype, progress=progress)
    if method in PACE_METHODS:
        shown = DEFAULT_PROFILE if profile is None else profile
        transition = replace(transition, profile=shown if isinstance(shown, str) else ",".join(map(str, shown)))
    return transition


def _calibrated_pace(motion_model: PretrainedModel, source: str | None, target: str | None,
                     timeline: Sequence[tuple[str, int]] | None, profile: Profile | None,
                     guidance_scale: float | str) -> CalibratedSchedule:  # fmt: skip
    """The calibrated schedule of the transition's pair (`calibrated_pace`), as UsageErrors."""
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


def check_stream(window_segments: int | None, commit_segments: int | None, continuing: bool) -> None:
    """UsageErrors for a window under 2 segments, a commit count outside 1 .. W - 1, or streaming a continuation."""
    if window_segments is None:
        return
    if window_segments < 2:
        raise UsageError(f"--stream must be at least 2 segments per window, got {window_segments}")
    if commit_segments is not None and not 1 <= commit_segments <= window_segments - 1:
        raise UsageError(f"--commit must be between 1 and --stream - 1 = {window_segments - 1}, got {commit_segments}")
    if continuing:
        raise UsageError("--stream cannot continue a clip (--continue-from): give one or the other")


def check_counts(num_segments: int, num_inference_steps: int) -> None:
    """UsageErrors for fewer than 2 segments or fewer than 1 step."""
    if num_segments < 2:
        raise UsageError(f"--segments must be at least 2 (the source and the target segment), got {num_segments}")
    if num_inference_steps < 1:
        raise UsageError(f"--steps must be at least 1, got {num_inference_steps}")


def sample_transition(
    motion_model: PretrainedModel,
    scheduler: SchedulerMixin,
    source: str | None,
    target: str | None,
    num_segments: int | None,
    guidance: str | TransitionGuidance | None,
    num_inference_steps: int,
    generator: torch.Generator,
    timeline: Sequence[tuple[str, int]] | None = None,
    continue_from: Clip | str | Path | None = None,
    *,
    knobs: MethodKnobs = MethodKnobs(),
    window_segments: int | None = None,
    commit_segments: int | None = None,
    latents: torch.Tensor | None = None,
    callback: Callable[[dict], dict | None] | None = None,
    dtype: torch.dtype | None = None,
    progress: bool = True,
) -> Transition:
    """Sample one transition with EDGE's sampler stepped by `scheduler`: what the CLI and the pipeline both run.

    The arguments are `MotionTransitionPipeline.__call__`'s, classes by name; `guidance` is a method name of
    `METHODS` (built with `knobs`) or a guider used as configured (`knobs` then left unset). `latents` (1, K, L, F)
    replace the initial noise and `callback` is the sampler's per-step callback (`LongRangeSampler.sample`); both
    need the whole sequence (no `window_segments`). `dtype` autocasts the model's calls (None: float32).
    """
    num_segments = resolve_segments(source, target, timeline, num_segments)
    check_counts(num_segments, num_inference_steps)
    check_stream(window_segments, commit_segments, continue_from is not None)
    if window_segments is not None and commit_segments is None:
        commit_segments = default_commit(window_segments)
    if timeline is None:
        conditions = {"source": torch.tensor(class_id(motion_model, source)),
                      "target": torch.tensor(class_id(motion_model, target))}  # fmt: skip
    else:
        conditions = {"timeline": [(torch.tensor(class_id(motion_model, name)), index)
                                   for name, index in timeline]}  # fmt: skip
        source, target = timeline[0][0], timeline[-1][0]
    guider, method = _guidance(guidance, knobs)
    model = motion_model.model
    preset = sampling_preset(motion_model, scheduler, dtype)
    sampler = preset.sampler
    known, clip_frames = None, None
    if continue_from is not None:
        clip = continue_from if isinstance(continue_from, Clip) else read_clip(continue_from)
        clip_frames = clip_features(clip, num_joints_from_features(model.config.nfeats), sampler.segment_length)
        known = clip_known_frames(clip_frames, motion_model.normalizer, num_segments, sampler.segment_length,
                                  sampler.overlap)  # fmt: skip
    common = dict(null=null_condition(model), num_segments=num_segments, feature_dim=model.config.nfeats,
                  guidance=guider, num_inference_steps=num_inference_steps, eta=preset.eta, generator=generator,
                  progress=progress, **conditions)  # fmt: skip
    start = time.perf_counter()
    result, streamed = None, None
    if window_segments is None:
        result = sampler.sample(known=known, latents=latents, callback=callback, **common)
        segments = result.segments[0]
    else:
        committed = list(sampler.stream(window_segments=window_segments, commit_segments=commit_segments, **common))
        segments, streamed = _streamed(committed, window_segments, commit_segments, sampler.scheduler.timesteps)
    wall_time = time.perf_counter() - start
    segments = motion_model.normalizer.unnormalize(segments.to(torch.float32))
    if clip_frames is not None:
        segments = continue_clip(segments, clip_frames, sampler.overlap)
    motion = assemble_motion(segments, sampler.overlap)
    config = guider.config
    return Transition(motion, result, method, source, target, motion_model.classes, generator.initial_seed(),
                      sampler.segment_length, sampler.overlap, config.guidance_scale, config.lam, wall_time,
                      None if timeline is None else tuple((name, int(index)) for name, index in timeline),
                      None if continue_from is None else clip.source,
                      0 if clip_frames is None else clip_frames.shape[0], streamed,
                      getattr(config, "trust_region", None), config.stitching,
                      continuation_blend_frames=0 if known is None else known.blend_frames)  # fmt: skip


def sampling_preset(motion_model: PretrainedModel, scheduler: SchedulerMixin,
                     dtype: torch.dtype | None = None) -> SamplingPreset:  # fmt: skip
    """EDGE's sampling preset for the model (a new one per call), stepped by `scheduler`."""
    preset = edge_sampling_preset(motion_model.model, normalizer=motion_model.normalizer, dtype=dtype)
    preset.sampler.prediction_type = resolve_prediction_type(scheduler, preset.sampler.prediction_type)
    preset.sampler.scheduler = scheduler
    return preset


def _guidance(guidance: str | TransitionGuidance | None, knobs: MethodKnobs) -> tuple[TransitionGuidance, str]:
    """The guider and its method name: built from a method name (`make_guidance`) or given."""
    if guidance is None or isinstance(guidance, str):
        method = "mdpa" if guidance is None else guidance
        scale = DEFAULT_GUIDANCE_SCALE if knobs.guidance_scale is None else knobs.guidance_scale
        return make_guidance(check_method(method), scale, stitching=knobs.stitching or DEFAULT_STITCHING,
                             lam=knobs.lam, trust_region=knobs.trust_region), method
    if not isinstance(guidance, TransitionGuidance):
        raise TypeError(f"`guidance` must be a method name (one of {', '.join(METHODS)}) or a guider "
                        f"(ControlEnergyGuidance, ScheduleGuidance), got {type(guidance).__name__}")
    given = [name for name, value in vars(knobs).items() if value is not None]
    if given:
        raise UsageError(f"{', '.join(given)} configure a named method: set them on the guider itself")
    return guidance, _method_name(guidance)


def _method_name(guider: TransitionGuidance) -> str:
    """The `METHODS` name of a guider (``"mdpa"``, ``"mdpa-adam"``, a schedule's name), else its class name."""
    if isinstance(guider, ControlEnergyGuidance):
        return "mdpa" if guider.config.solver == "exact" else f"mdpa-{guider.config.solver}"
    if isinstance(guider, ScheduleGuidance):
        return str(guider.config.schedule)
    return type(guider).__name__
