"""Long-range sampling: K overlapping segments denoised together, hard-stitched, mixed per segment.

The denoiser contract, used everywhere in this package::

    model_fn(x, t, cond) -> prediction
        x: (N, L, *F) noisy segments; t: (N,) timesteps in the scheduler's dtype;
        cond: (N, *S) conditions stacked on dim 0 (class ids, embeddings, feature windows);
        returns the model's native prediction (eps, x0, v or flow velocity), shaped like x: a tensor, an
        output object with a ``.sample`` tensor (diffusers' ``UNet2DOutput``, ``Transformer2DModelOutput``)
        or a tuple whose first element is it (diffusers' ``return_dict=False``); anything else is a TypeError.

N is ``B * (number of segment predictions)`` of one step, batch-major; ``max_batch_size`` splits it. Conditions
are tensors (a Python int is a class id, ``torch.tensor(3)``; floats, strings and None are refused): shared by
the batch, with a leading K axis per segment, or with ``per_sample=True`` a leading batch axis first, so that
every batch element travels between its own source and target (:mod:`dpa_guidance.timeline`). The guider loop of
:mod:`dpa_guidance.guidance` calls the user's own ``denoise_segments`` on whole (B, K, L, *F) latents instead.

Per step (docs/method.md): one model call on a batch holding every segment's unconditional,
source and target inputs; the guidance picks the weights; the mixed prediction is stitched
(:mod:`dpa_guidance.stitching`: ``"copy"`` writes ``P_k+1[:o] <- P_k[L-o:]``, ``"average"`` and ``"crossfade"``
give both segments a windowed mean); an optional ``denoised_fn`` constrains its x0 estimate frame by frame;
every segment steps with the same copied noise; the state overlaps are
copied again (``x_k+1[:o] <- x_k[L-o:]``) after every step, the last included.

The segments travel from ``source`` to ``target``, or along a ``timeline`` of waypoints through more
than two domains (:mod:`dpa_guidance.timeline`). The guidance's ``mixing`` picks the update: ``"cfg"``
steps with the mixed prediction, ``"cfg++"`` re-noises with the unconditional eps (:mod:`dpa_guidance.cfgpp`).
``known`` frames continue a given motion (RePaint-style replacement after every step, :mod:`dpa_guidance.known`);
:meth:`LongRangeSampler.stream` generates an open-ended sequence window by window on top of them.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from tqdm.auto import tqdm, trange

from .conversions import StepLevels, from_x0, is_stochastic, resolve_prediction_type, scheduler_levels, to_x0
from .energy import _to_device
from .guidance import ControlEnergyGuidance, TransitionGuidance, stack_records
from .known import KnownFrames, finish_known, impose_known
from .scheduler_step import NonFiniteStep, guarded_step, non_finite_step_message
from .solvers import NonFiniteSystem
from .stitching import (
    DEFAULT_BLEND_WINDOW,
    DEFAULT_STITCHING,
    check_stitching,
    overlap_add,
    stitch_overlaps,
    stitch_overlaps_,
)
from .timeline import SegmentConditions, Waypoint, segment_conditions, segment_positions, window_conditions

ModelFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], Any]  # a tensor, an output with .sample or a tuple


@dataclass
class SampleResult:
    """What :meth:`LongRangeSampler.sample` returns; per-step records are stacked over the steps."""

    segments: torch.Tensor  # (B, K, L, *F) final segments, overlaps identical
    sequence: torch.Tensor  # (B, L + (K-1)(L-o), *F) cross-faded long sequence
    weights: torch.Tensor  # (steps, B, K) mixing weights used at each step
    energy: torch.Tensor  # (steps, B) raw control energy sum_k mean(u_k^2) (c_t = 1)
    overlap_cost: torch.Tensor  # (steps, B) overlap cost C before stitching
    objective: torch.Tensor  # (steps, B) J with the step's c_t
    energy_scale: torch.Tensor  # (steps, B) the c_t of each step
    guidance_scale: torch.Tensor  # (steps,) the CFG weight of each step
    timesteps: torch.Tensor  # (steps,)
    diagnostics: list[dict] = field(default_factory=list)  # solver diagnostics per step


@dataclass
class StreamedSegment:
    """One committed segment of :meth:`LongRangeSampler.stream`."""

    index: int  # the segment's place in the whole sequence, 0 .. K - 1
    segment: torch.Tensor  # (B, L, *F) the final segment; its first o frames are the previous one's last o
    weights: torch.Tensor  # (steps, B) its mixing weight at each step of its window


def default_commit(window_segments: int) -> int:
    """The commit :meth:`LongRangeSampler.stream` takes by default: ``W - 1``, one segment of look-ahead.

    Committing all but the last segment of a window is the fastest a window can stream (each segment costs
    about ``W / (W - 1)`` segments' denoising; C = 1 costs W) while every committed segment
    is still denoised together with the segment after it, which shares its tail.
    """
    return max(int(window_segments) - 1, 1)


def assemble_segments(segments: torch.Tensor, overlap: int) -> torch.Tensor:
    """Overlap-add (B, K, L, *F) segments into (B, L + (K-1)(L-o), *F) with a linear cross-fade.

    Each overlap is blended with weights ``(i + 1) / (o + 1)`` for the incoming segment
    (`dpa_guidance.stitching.overlap_add`); sampled segments agree on their overlaps, so the fade leaves them
    unchanged.
    """
    return overlap_add(segments, overlap, "crossfade", "linear")


def slice_windows(sequence: torch.Tensor, length: int, stride: int) -> torch.Tensor:
    """Cut (B, T, *F) into windows (B, W, length, *F) starting every ``stride`` frames."""
    T = sequence.shape[1]
    if not (0 < length <= T and stride > 0):
        raise ValueError(f"need 0 < length <= {T} and stride > 0, got length={length}, stride={stride}.")
    starts = range(0, T - length + 1, stride)
    return torch.stack([sequence[:, s : s + length] for s in starts], dim=1)


class LongRangeSampler:
    """Samples K overlapping segments that travel from a source to a target condition (or along a timeline).

    Args:
        model_fn: the denoiser (see the module docstring).
        scheduler: one of ``conversions.SUPPORTED_SCHEDULERS`` (DDIM, DDPM, DPM-Solver multistep,
            flow-matching Euler); others are refused with the supported list.
        prediction_type: the model's output; default the scheduler's ``config.prediction_type``
            (``"flow"`` for flow-matching schedulers and DPM-Solver's ``"flow_prediction"``); a
            mismatch with the scheduler is refused.
        segment_length: frames per segment ``L`` (required: your model's window length; a preset such as
            :func:`dpa_guidance.edge_preset` gives its model's).
        overlap: frames ``o`` shared by consecutive segments, ``0 <= o < L`` (required; EDGE: L/2).
        root_channels: feature channels of the root translation (for root alignment).
        max_batch_size: split the model call (B * (3K - 2) segments) into the fewest chunks of at most this
            size, of equal sizes (to one).
        use_clipped_model_output: passed to schedulers that take it (EDGE re-derives eps from the
            clipped x0).
        stitching: None (default). The guidance's configuration alone decides how the mixed predictions agree on
            the overlaps (``ControlEnergyGuidance(stitching=...)``, default
            `dpa_guidance.stitching.DEFAULT_STITCHING`); a value here is a check, kept for callers that name it:
            sampling with a guidance whose stitching differs raises a ValueError (set it on the guidance,
            ``guidance.new(stitching=...)``). The state and the noise are always copied.
        blend_window: None (default), or a check of the guidance's ``blend_window`` like ``stitching``.
        denoised_fn: applied to the x0 estimate of the stitched prediction (B, K, L, *F) before every scheduler
            step (as in guided-diffusion's ``denoised_fn``): a projection onto the representation's constraints,
            e.g. unit 6D rotation rows. Called ``denoised_fn(x0)``, or ``denoised_fn(x0, t)`` with the step's
            timestep where it takes two arguments; it must keep the stitched overlaps identical.
        critic_fn: a critic ``critic_fn(x0, t) -> (N,)`` log density ratios (:mod:`dpa_guidance.critic`), used by
            guidance with a ``critic_scale``; None: none.
    """

    def __init__(
        self,
        model_fn: ModelFn,
        scheduler,
        prediction_type: str | None = None,
        segment_length: int | None = None,
        overlap: int | None = None,
        root_channels: Sequence[int] = (),
        max_batch_size: int | None = None,
        use_clipped_model_output: bool = False,
        stitching: str | None = None,
        blend_window: str | None = None,
        denoised_fn: Callable[..., torch.Tensor] | None = None,
        critic_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
    ) -> None:
        if not callable(model_fn):
            raise TypeError("`model_fn` must be callable as model_fn(x, t, cond).")
        self.model_fn = model_fn
        self.scheduler = scheduler
        self.prediction_type = resolve_prediction_type(scheduler, prediction_type)
        if segment_length is None or overlap is None:
            raise ValueError("`segment_length` and `overlap` are required: L, the frames of one segment your model "
                             "denoises (its window length), and o, the frames consecutive segments share, 0 <= o < L "
                             "(e.g. LongRangeSampler(model_fn, scheduler, segment_length=L, overlap=L // 2)); "
                             "dpa_guidance.edge_preset(model_fn) gives EDGE's.")
        if int(segment_length) < 1:
            raise ValueError(f"`segment_length` must be >= 1, got {segment_length}.")
        if not 0 <= int(overlap) < int(segment_length):
            raise ValueError(f"`overlap` must satisfy 0 <= overlap < segment_length={segment_length}, "
                             f"got {overlap}.")
        if max_batch_size is not None and int(max_batch_size) < 1:
            raise ValueError(f"`max_batch_size` must be None or >= 1, got {max_batch_size}.")
        self.segment_length, self.overlap = int(segment_length), int(overlap)
        self.root_channels = tuple(int(c) for c in root_channels)
        self.max_batch_size = max_batch_size
        self.use_clipped_model_output = use_clipped_model_output
        check_stitching(stitching or DEFAULT_STITCHING, blend_window or DEFAULT_BLEND_WINDOW)
        self.stitching, self.blend_window = stitching, blend_window  # checks only: the guidance's decide
        if denoised_fn is not None and not callable(denoised_fn):
            raise TypeError("`denoised_fn` must be None or callable as denoised_fn(x0) -> x0.")
        if critic_fn is not None and not callable(critic_fn):
            raise TypeError("`critic_fn` must be None or callable as critic_fn(x0, t) -> log density ratios.")
        self.denoised_fn, self.critic_fn = denoised_fn, critic_fn

    @torch.no_grad()
    def sample(
        self,
        source: torch.Tensor | None = None,
        target: torch.Tensor | None = None,
        null: torch.Tensor | None = None,
        num_segments: int | None = None,
        batch_size: int = 1,
        feature_dim: int | Sequence[int] | None = None,
        guidance: TransitionGuidance | None = None,
        num_inference_steps: int = 50,
        eta: float = 0.0,
        generator: torch.Generator | None = None,
        latents: torch.Tensor | None = None,
        per_segment: bool | None = None,
        callback: Callable[[dict], None] | None = None,
        progress: bool = True,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
        timeline: Sequence[Waypoint] | None = None,
        known: KnownFrames | None = None,
        per_sample: bool = False,
    ) -> SampleResult:
        """Run the reverse process and return the segments, the long sequence and per-step records.

        Args:
            source: the source condition (first segment), a tensor (a class id ``torch.tensor(3)``, an int is
                taken as one; an embedding; a feature window); a leading K axis gives each segment its own.
            target: the target condition (last segment), same layout.
            null: the unconditional condition, same layout (required): your model's own unconditional label or
                embedding (what it was trained with under classifier-free dropout; -1 only if your model_fn takes
                -1 as unconditional, as `dpa_guidance.testing`'s toy and `dpa_edge` do).
            num_segments: K >= 2 (required).
            batch_size: B.
            feature_dim: trailing feature shape F of a frame (an int, a tuple, or ``()`` for scalar frames);
                required unless ``latents`` are given, whose trailing shape it then is.
            guidance: a :class:`ControlEnergyGuidance` (default) or :class:`ScheduleGuidance`.
            num_inference_steps: denoising steps (>= 1).
            eta: DDIM noise (0 deterministic, 1 ancestral as EDGE); schedulers without eta ignore it.
            generator: seeds the initial noise and the per-step noise.
            latents: (B, K, L, *F) initial noise instead of a draw (stitched on entry).
            per_segment: whether conditions carry a leading K axis; None infers it (see
                :func:`dpa_guidance.timeline.stack_conditions`).
            callback: called after every step with ``{"i", "t", "x", "denoised", "weights"}`` (x the new state,
                denoised the step's x0 estimate, both (B, K, L, *F); weights (B, K)); it may return a dict whose
                ``"x"`` replaces the state (same shape; its overlaps are copied again), as diffusers'
                ``callback_on_step_end`` replaces the latents. Any other return leaves the state.
            progress: show a tqdm bar.
            device: where the state lives (default: the latents', or CPU).
            dtype: the state's dtype when drawn here (default float32).
            timeline: instead of ``source`` and ``target``, waypoints ``[(condition, segment_index), ...]``
                with strictly increasing indices from 0 to K - 1 (``-1``: the last segment); each segment
                mixes the pair of waypoints around it, waypoint segments are pinned to their condition
                (:mod:`dpa_guidance.timeline`). Two waypoints at 0 and K - 1 equal ``source``/``target``.
            known: :class:`~dpa_guidance.known.KnownFrames`, clean values of some frames (values (B or 1, K, L,
                *F), mask (K, L)), e.g. ``KnownFrames.from_sequence(clip, K, L, o)`` for the first frames of the
                sequence: after every step they are replaced by the values noised to the next level, and
                ``result.segments`` holds them exactly (RePaint; :mod:`dpa_guidance.known`). With
                ``blend_frames=b > 0`` the residual between the known values and the final state on them is
                faded into the ``b`` generated frames next to every known block, so the junction continues the
                known frames (:func:`~dpa_guidance.known.finish_known`). None: nothing known.
            per_sample: every condition (``null`` included) has a leading batch axis of B, or 1 to share it, before
                the optional K axis: batch element b travels from ``source[b]`` to ``target[b]`` (or along the
                timeline's conditions ``[b]``; the waypoints' segment indices are shared). E.g. ``source=torch.
                tensor([0, 2]), target=torch.tensor([1, 1]), null=torch.tensor([-1]), batch_size=2``. Default
                False: conditions are shared by the batch (a (B,) condition is a feature shape, not a batch).
        """
        guidance = self._check_guidance(guidance)
        K, B, N = _check_counts(null, num_segments, batch_size, num_inference_steps, eta)
        shape = (B, K, self.segment_length) + _feature_shape(feature_dim, latents)
        if known is not None:
            if not isinstance(known, KnownFrames):
                raise TypeError(f"`known` must be a KnownFrames (values, mask), got {type(known).__name__}.")
            known.check(shape, self.overlap)
        x = self._initial_state(shape, latents, generator, device, dtype)
        conds = segment_conditions(null, K, source, target, timeline, per_segment, x.device,
                                   batch_size=B if per_sample else None)
        return self._denoise(x, conds, guidance, N, eta, generator, known=known, callback=callback,
                             progress=progress)

    def stream(
        self,
        source: torch.Tensor | None = None,
        target: torch.Tensor | None = None,
        null: torch.Tensor | None = None,
        num_segments: int | None = None,
        window_segments: int = 6,
        commit_segments: int | None = None,
        batch_size: int = 1,
        feature_dim: int | Sequence[int] | None = None,
        guidance: TransitionGuidance | None = None,
        num_inference_steps: int = 50,
        eta: float = 0.0,
        generator: torch.Generator | None = None,
        per_segment: bool | None = None,
        progress: bool = True,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
        timeline: Sequence[Waypoint] | None = None,
        per_sample: bool = False,
    ) -> Iterator[StreamedSegment]:
        """Generate an open-ended sequence window by window, yielding every segment as soon as it is final.

        A window of ``W = window_segments`` consecutive segments is denoised with :meth:`sample`'s loop; its
        first ``C = commit_segments`` segments are then committed (yielded) and the next window starts at the
        first uncommitted segment, with fresh noise. Its first segment's first ``o`` frames are the last
        committed segment's last ``o`` frames, held as known frames (:mod:`dpa_guidance.known`), so committed
        segments join exactly on their overlaps; the window's other ``W - C`` segments are look-ahead, re-made
        by the next window. The last window holds the remaining segments and commits them all. The state,
        the model batch and the records are those of one window, whatever ``num_segments``; the caller keeps
        what it needs (``assemble_segments(torch.stack([s.segment for s in segments], 1), o)``).

        Conditions and weights follow the global layout: each window takes its segments' conditions, the
        pins that fall in it (the source pin in the first window, the target pin in the last, a timeline's
        waypoints where they fall) and its segments' global positions (:func:`dpa_guidance.timeline.
        segment_positions`) for the ramp init, the prior and the schedules. A window that holds every segment
        is exactly :meth:`sample`. With ``o = 0`` windows are independent (nothing is shared to hold).

        Args:
            source: the source condition, as in :meth:`sample`; a leading K axis holds all K segments'.
            target: the target condition, same layout.
            null: the unconditional condition, same layout (required).
            num_segments: K >= 2 segments of the whole sequence (required).
            window_segments: W >= 2, segments denoised together (default 6). A larger window costs less per
                segment (about ``W / C`` segments' denoising each) but holds more memory and makes the first
                segment wait for a larger window.
            commit_segments: C, segments committed per window, ``1 <= C <= W - 1``; None (default): ``W - 1``
                (:func:`default_commit`). The trade-off: a committed segment was denoised with the ``W - C``
                segments after it (its look-ahead), and every segment costs about ``W / C`` segments'
                denoising. A smaller commit looks further ahead and costs more: C = 1 looks W - 1 segments
                ahead and denoises every segment W times; the default looks one segment ahead (the next
                segment, whose head is the committed segment's tail, shapes it) at about ``W / (W - 1)`` times
                the whole sequence's cost. A model whose small batches cost more per sequence needs a larger
                window (the measured trade-offs: `docs/benchmarks.md`, "Streaming").
            batch_size: B.
            feature_dim: trailing feature shape F of a frame (an int, a tuple, or ``()``; required).
            guidance: a :class:`ControlEnergyGuidance` (default) or :class:`ScheduleGuidance`.
            num_inference_steps: denoising steps of every window (>= 1).
            eta: DDIM noise, as in :meth:`sample`.
            generator: draws every window's noise, so a seed reproduces the stream.
            per_segment: whether conditions carry a leading K axis (None infers it).
            progress: show a tqdm bar over the committed segments.
            device: where the state lives (default CPU).
            dtype: the state's dtype.
            timeline: waypoints over the whole sequence instead of ``source`` and ``target``, as in :meth:`sample`.
            per_sample: conditions with a leading batch axis, one transition per batch element, as in :meth:`sample`.

        Yields:
            :class:`StreamedSegment` for segments 0, 1, ..., K - 1 in order.
        """
        guidance = self._check_guidance(guidance)
        K, B, N = _check_counts(null, num_segments, batch_size, num_inference_steps, eta)
        W = int(window_segments)
        C = default_commit(W) if commit_segments is None else int(commit_segments)
        if W < 2:
            raise ValueError(f"`window_segments` must be >= 2, got {window_segments}.")
        if not 1 <= C <= W - 1:
            raise ValueError(f"`commit_segments` must satisfy 1 <= commit_segments <= window_segments - 1 = {W - 1}, "
                             f"got {commit_segments}.")
        like = torch.empty(0, device=device, dtype=dtype)
        features = _feature_shape(feature_dim)
        conds = segment_conditions(null, K, source, target, timeline, per_segment, like.device,
                                   batch_size=B if per_sample else None)
        return self._stream(conds, K, W, C, (B,) + features, guidance, N, eta, generator, like, progress)

    # ---------------------------------------------------------------------------------- internals
    def _check_guidance(self, guidance: TransitionGuidance | None) -> TransitionGuidance:
        """:func:`_check_guidance`, and the sampler's optional ``stitching`` / ``blend_window`` checks against it."""
        guidance = _check_guidance(guidance, self.scheduler)
        for name in ("stitching", "blend_window"):
            mine, theirs = getattr(self, name), guidance.config.get(name)
            if mine is not None and mine != theirs:
                raise ValueError(f"LongRangeSampler(..., {name}={mine!r}) but the guidance's {name} is {theirs!r}: "
                                 f"the guidance alone decides it; set it there (guidance.new({name}={mine!r})) and "
                                 f"leave the sampler's {name} None.")
        return guidance

    @torch.no_grad()
    def _stream(self, conds, K, W, C, batch_features, guidance, N, eta, generator, like, progress):
        """The windows of :meth:`stream` (arguments checked there)."""
        positions = segment_positions(conds.pins, K, dtype=torch.float64)
        L, o = self.segment_length, self.overlap
        self.scheduler.set_timesteps(N)  # every window has the same steps: their levels are read once
        levels = self._step_levels(eta)
        tail, start = None, 0
        with tqdm(total=K, disable=not progress, desc="streaming") as bar:
            while start < K:
                size = min(W, K - start)
                commit = size if start + W >= K else C
                shape = batch_features[:1] + (size, L) + batch_features[1:]
                x = self._initial_state(shape, None, generator, like.device, like.dtype)
                known = None if tail is None or o == 0 else KnownFrames.from_sequence(tail, size, L, o)
                window = window_conditions(conds, start, size)
                result = self._denoise(x, window, guidance, N, eta, generator, known=known,
                                       positions=None if size == K else positions[start:start + size],
                                       levels=levels, assemble=False)
                for j in range(commit):
                    yield StreamedSegment(start + j, result.segments[:, j].clone(), result.weights[:, :, j].clone())
                    bar.update()
                tail = result.segments[:, commit - 1, L - o:].clone()
                start += commit

    def _denoise(self, x, conds: SegmentConditions, guidance, num_inference_steps, eta, generator, known=None,
                 positions=None, callback=None, progress=False, levels: Sequence[StepLevels] | None = None,
                 assemble: bool = True) -> SampleResult:
        """The reverse process from the stitched initial state x (B, K, L, *F); arguments checked by the caller.

        Every step is `_step` (docs/method.md's numbered step), the stitchings in place on the overlaps. On an
        accelerator the only host sync of a step is the exact or Adam solver's (`MixingProblem._host_system`); the
        model's output is checked for NaN and inf there at the end of the run (at once on the CPU, where it is free).
        """
        K = x.shape[1]
        masks = guidance.required_predictions(K, conds.pins, positions)
        batch = _ModelBatch(x.shape[0], K, *(m.cpu() for m in masks), conds, x.device)
        # The timesteps stay on the host (the levels and diffusers' step read them there); the model's copy
        # goes to the device once.
        self.scheduler.set_timesteps(num_inference_steps)
        timesteps = self.scheduler.timesteps
        levels = self._step_levels(eta) if levels is None else levels
        model_timesteps = timesteps.to(x.device)
        step_kwargs, noise_in_step = self._step_kwargs(eta, generator)
        run = _Run(batch, guidance, conds, positions, generator, known, callback, model_timesteps, step_kwargs,
                   noise_in_step, _FiniteCheck(x.device), len(timesteps))
        records = []
        for i in trange(len(timesteps), disable=not progress, desc="sampling"):
            x, record = self._step(run, x, i, timesteps[i], levels[i], records[-1].weights if records else None)
            records.append(record)
        run.finite.finish(timesteps)
        sequence = assemble_segments(x, self.overlap) if assemble else x.new_empty(0)  # a window's is not needed
        return SampleResult(segments=x, sequence=sequence, **stack_records(records))

    def _step(self, run: _Run, x: torch.Tensor, i: int, t: torch.Tensor, level: StepLevels,
              previous: torch.Tensor | None) -> tuple[torch.Tensor, Any]:
        """Denoising step ``i`` of the state x (B, K, L, *F), numbered as docs/method.md's "One sampling step"."""
        # 1. One model call on every segment's unconditional, source and target inputs (pinned ends: fewer).
        out = self._call_model(run.batch.inputs(x), run.model_timesteps[i], run.batch.cond, run.batch.suspect)
        U, A, T = run.batch.predictions(out, x.shape)
        # 2.-3. The guidance builds the step's problem, chooses w and stitches the mixed prediction P(w); 7. its
        # records (E, C, J of the chosen w) come from the quantities the step already has.
        try:
            prediction, problem, record = run.guidance.mix(
                x, U, A, T, levels=level, prediction_type=self.prediction_type, overlap=self.overlap,
                root_channels=self.root_channels, step=i, num_steps=run.num_steps, timestep=t, previous=previous,
                generator=run.generator, pins=run.conds.pins, positions=run.positions, prepared=True,
                critic_fn=self.critic_fn,
            )
        except NonFiniteSystem:  # the exact solver met a NaN: say whose
            run.finite.check(out, i, t)
            raise
        run.finite.check(out, i, t, summary=record.energy)
        # 4. Optionally the x0 estimate through `denoised_fn`, the prediction re-derived from it.
        if self.denoised_fn is not None:
            prediction = self._denoised(prediction, problem.x_t, level.level, t)
        # 5. The scheduler steps every segment with the same copied noise (where it takes `variance_noise`).
        if run.noise_in_step:
            run.step_kwargs["variance_noise"] = stitch_overlaps_(_randn(x.shape, run.generator, x), self.overlap)
        model_output, sample = run.guidance.step_inputs(prediction, problem)  # cfg: (P, x_t)
        x = guarded_step(self.scheduler, model_output, t, sample, step=i, check=False, **run.step_kwargs).prev_sample
        run.finite.check_step(self.scheduler, model_output, sample, x, i, t)
        if run.known is not None:  # RePaint: known frames at the next level; exactly the known values at the end
            if i == run.num_steps - 1:  # with known.blend_frames, the residual fades into the neighbours
                x = finish_known(x, run.known, self.overlap)
            else:
                noise = stitch_overlaps_(_randn(x.shape, run.generator, x), self.overlap)
                x = impose_known(x, run.known, level.level_next, noise)
        # 6. The state's overlaps copied again (`x_k+1[:o] <- x_k[L-o:]`), the step's new tensor in place.
        x = stitch_overlaps_(x, self.overlap)
        if run.callback is not None:
            denoised = to_x0(prediction, problem.x_t, self.prediction_type, level.level)
            x = _callback_state(run.callback({"i": i, "t": t, "x": x, "denoised": denoised, "weights": record.weights}),
                                x, self.overlap)
        return x, record

    def _step_levels(self, eta: float) -> list[StepLevels]:
        """Every step's noise levels (after ``set_timesteps``), kept while the scheduler, its steps and eta stay."""
        scheduler = self.scheduler
        key = (float(eta), scheduler.timesteps.tolist(), getattr(scheduler, "sigmas", torch.empty(0)).tolist())
        cached = getattr(self, "_levels_cache", None)
        if cached is None or cached[0] is not scheduler or cached[1] != key:
            levels = [scheduler_levels(scheduler, i, eta) for i in range(len(scheduler.timesteps))]
            self._levels_cache = cached = (scheduler, key, levels)
        return cached[2]

    def _denoised(self, prediction: torch.Tensor, x_t: torch.Tensor, level, t: torch.Tensor) -> torch.Tensor:
        """The prediction whose x0 estimate went through `denoised_fn` (x0 models: the prediction itself)."""
        project = self.denoised_fn if _arity(self.denoised_fn) < 2 else functools.partial(_with_t, self.denoised_fn, t)
        if self.prediction_type == "sample":
            return project(prediction)
        x0 = project(to_x0(prediction, x_t, self.prediction_type, level))
        return from_x0(x0, x_t, self.prediction_type, level)

    def _initial_state(self, shape, latents, generator, device, dtype) -> torch.Tensor:
        if latents is not None:
            if tuple(latents.shape) != shape:
                raise ValueError(f"`latents` must be (batch, segments, length, *features) = {shape}, "
                                 f"got {tuple(latents.shape)}.")
            if not torch.isfinite(latents).all():
                raise ValueError("`latents` contains NaN or inf.")
            x = latents.to(device) if device is not None else latents
        else:
            like = torch.empty(0, device=device, dtype=dtype)
            x = _randn(shape, generator, like) * getattr(self.scheduler, "init_noise_sigma", 1.0)  # flow: none, 1
        return stitch_overlaps(x, self.overlap)

    def _step_kwargs(self, eta: float, generator) -> tuple[dict, bool]:
        """Keyword arguments for ``scheduler.step`` and whether stitched noise is passed each step."""
        params = inspect.signature(self.scheduler.step).parameters
        kwargs: dict = {}
        if "eta" in params:
            kwargs["eta"] = float(eta)
        if "use_clipped_model_output" in params:
            kwargs["use_clipped_model_output"] = self.use_clipped_model_output
        noise_in_step = "variance_noise" in params and is_stochastic(self.scheduler, eta)
        if not noise_in_step and "generator" in params:
            kwargs["generator"] = generator  # the state constraint alone keeps the overlaps
        return kwargs, noise_in_step

    def _call_model(self, x, t, cond, suspect_batch_axis=False) -> torch.Tensor:
        """``model_fn`` on x (N, L, *F) at timestep t (0-dim), chunked by ``max_batch_size``, checked for its shape.

        NaN and inf are the caller's to check (`_FiniteCheck`).
        """
        n = x.shape[0]
        cuts = chunk_cuts(n, self.max_batch_size)
        ts = t.expand(n)
        outs = [self._call_chunk(x[a:b], ts[a:b], cond[a:b], suspect_batch_axis) for a, b in zip(cuts, cuts[1:])]
        out = torch.cat(outs) if len(outs) > 1 else outs[0]
        if out.shape != x.shape:
            raise ValueError(f"model_fn must return a prediction shaped like x {tuple(x.shape)}, "
                             f"got {tuple(out.shape)}.")
        return out.to(x.dtype)

    def _call_chunk(self, x, t, cond, suspect_batch_axis) -> torch.Tensor:
        """``model_fn`` on one chunk, its output read by :func:`_as_prediction`; its errors get a note of the shapes.

        An IndexError (an embedding given a label it does not have) is refused as a ValueError that says ``null`` is
        the model's own unconditional label.
        """
        try:
            out = self.model_fn(x, t, cond)
        except IndexError as error:
            raise ValueError(_label_message(cond, error)) from error
        except Exception as error:
            hint = ("; if cond's second axis holds one condition per batch element, pass per_sample=True (without "
                    "it a (B,) condition is one condition of shape (B,), shared by the batch)"
                    if suspect_batch_axis else "")
            if isinstance(error, RuntimeError) and "shape" in str(error):
                hint += (f"; segment_length={self.segment_length}: is it a length your model takes (its window "
                         "length)?")
            error.add_note(f"in model_fn(x, t, cond) with x {tuple(x.shape)} (N, L, *F), t {tuple(t.shape)}, "
                           f"cond {tuple(cond.shape)} (N, *S){hint}.")
            raise
        return _as_prediction(out)


def _label_message(cond: torch.Tensor, error: IndexError) -> str:
    """What an IndexError inside ``model_fn`` says: the labels it got, and what ``null`` is."""
    labels = ""
    if not cond.is_floating_point() and cond.numel():
        labels = f" (conditions from {int(cond.min())} to {int(cond.max())})"
    return (f"model_fn raised IndexError: {error}{labels}. Is every condition a label your model has? `null` is "
            "your model's own unconditional label (e.g. the id of the null class it was trained with under "
            "classifier-free dropout), not a fixed marker: null=-1 works only for a model that treats -1 as "
            "unconditional (dpa_guidance.testing's toy, dpa_edge's models).")


def _callback_state(returned, x: torch.Tensor, overlap: int) -> torch.Tensor:
    """The state after a ``callback``: its returned ``"x"`` (checked, stitched), else x."""
    if not isinstance(returned, Mapping) or returned.get("x") is None or returned["x"] is x:
        return x
    new = returned["x"]
    if not isinstance(new, torch.Tensor) or new.shape != x.shape:
        got = tuple(new.shape) if isinstance(new, torch.Tensor) else type(new).__name__
        raise ValueError(f"the callback's returned 'x' must be the state's shape {tuple(x.shape)}, got {got}.")
    return stitch_overlaps(new.to(device=x.device, dtype=x.dtype), overlap)



@dataclass
class _Run:
    """What every step of one `LongRangeSampler._denoise` run shares."""

    batch: _ModelBatch
    guidance: TransitionGuidance
    conds: SegmentConditions
    positions: Any
    generator: Any
    known: KnownFrames | None
    callback: Callable | None
    model_timesteps: torch.Tensor
    step_kwargs: dict
    noise_in_step: bool
    finite: _FiniteCheck
    num_steps: int


def chunk_cuts(n: int, max_size: int | None) -> list[int]:
    """Boundaries of the fewest chunks of at most ``max_size`` of n items, sizes within one (26 by 7: 6 7 6 7)."""
    parts = -(-n // max_size) if max_size else 1
    return [i * n // parts for i in range(parts + 1)]


class _ModelBatch:
    """The layout of one step's model call, fixed for a run: which segments' states go in, with which conditions.

    The batch holds every segment's unconditional input, then the source inputs of the segments that need
    them, then the target inputs, each batch-major; it is one gather of the state. The conditions are stacked
    once per run. :meth:`predictions` reads U, A and T (B, K, L, *F) back, the unneeded A and T entries holding
    the other prediction (:func:`~dpa_guidance.guidance.fill_unused`): views where they lie in order, else one
    gather each.
    """

    def __init__(self, batch_size: int, num_segments: int, need_source: torch.Tensor, need_target: torch.Tensor,
                 conds: SegmentConditions, device: torch.device) -> None:
        B, K = batch_size, num_segments
        if not bool((need_source | need_target).all()):
            raise ValueError("every segment needs the source or the target prediction (required_predictions).")
        segments = torch.arange(B * K).reshape(B, K)
        masks = (torch.ones(K, dtype=torch.bool), need_source, need_target)
        rows = [segments[:, mask].reshape(-1) for mask in masks]
        self.B, self.K = B, K
        self.rows = torch.cat(rows).to(device)
        self.cond = torch.cat([_model_conditions(c, mask.to(device), B, conds.per_sample)
                               for mask, c in zip(masks, (conds.null, conds.source, conds.target))])
        self.suspect = not conds.per_sample and B > 1 and self.cond.dim() > 1 and self.cond.shape[1] == B
        # Where each segment's A and T sit in the output: its own row, else the other prediction's row.
        k_source, k_target = int(need_source.sum()), int(need_target.sum())
        source_row = torch.full((B, K), -1, dtype=torch.long)
        target_row = torch.full((B, K), -1, dtype=torch.long)
        source_row[:, need_source] = B * K + torch.arange(B * k_source).reshape(B, k_source)
        target_row[:, need_target] = B * (K + k_source) + torch.arange(B * k_target).reshape(B, k_target)
        source_row = torch.where(need_source, source_row, target_row)
        target_row = torch.where(need_target, target_row, source_row)
        self.source, self.target = (_as_slice(r.reshape(-1), device) for r in (source_row, target_row))

    def inputs(self, x: torch.Tensor) -> torch.Tensor:
        """The model's input (N, L, *F) from the state x (B, K, L, *F): one gather."""
        flat = x.reshape((self.B * self.K,) + x.shape[2:])
        return flat.index_select(0, self.rows)

    def predictions(self, out: torch.Tensor, shape: torch.Size) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """U, A, T (B, K, L, *F) from the model's output (N, L, *F)."""
        n = self.B * self.K
        U = out[:n].reshape(shape)
        A, T = (out[r] if isinstance(r, slice) else out.index_select(0, r) for r in (self.source, self.target))
        return U, A.reshape(shape), T.reshape(shape)


def _as_slice(index: torch.Tensor, device: torch.device) -> slice | torch.Tensor:
    """A slice where ``index`` (host) counts up by one from its first entry, else the index on ``device``."""
    start = int(index[0])
    if torch.equal(index, torch.arange(start, start + len(index))):
        return slice(start, start + len(index))
    return index.to(device)


class _FiniteCheck:
    """Refuses NaN and inf, naming where they arose: at once on the CPU, at the end of the run on an accelerator.

    Two places can make them: the model's output (:meth:`check`) and the scheduler's step (:meth:`check_step`,
    `dpa_guidance.scheduler_step.NonFiniteStep`: a step that made them from a finite output and state). On the CPU a
    summary tells: the step's energy record (every row of the model's output enters the energy's inner products,
    and a NaN or inf there leaves the record non-finite whatever the weights, 0 * inf included), or else a sum; only
    when it is not finite (or overflowed) are the elements looked at. Elsewhere reading a device value is a host
    sync, so each step's verdicts stay on the device and :meth:`finish` reads them all once after the last step and
    names the first (a NaN reaching the exact solver first is refused there, `dpa_guidance.solvers.NonFiniteSystem`).
    """

    def __init__(self, device: torch.device) -> None:
        self.eager = torch.device(device).type == "cpu"
        self.verdicts: list[torch.Tensor] = []
        self.places: list[tuple[int, bool]] = []  # each verdict's (step, whether it is the scheduler step's)
        self.scheduler = None

    def check(self, out: torch.Tensor, step: int, t: torch.Tensor, summary: torch.Tensor | None = None) -> None:
        if self.eager:
            summary = out.sum() if summary is None else summary
            if not torch.isfinite(summary).all() and not torch.isfinite(out).all():
                raise ValueError(_model_message(step, t))
        else:
            self.verdicts.append(torch.isfinite(out).all())
            self.places.append((step, False))

    def check_step(self, scheduler, model_output: torch.Tensor, sample: torch.Tensor, x: torch.Tensor, step: int,
                   t: torch.Tensor) -> None:
        """The scheduler's step from a finite prediction and state gave x: refuse NaN and inf in it."""
        if self.eager:
            if not torch.isfinite(x.sum()) and not torch.isfinite(x).all():
                if torch.isfinite(model_output).all() and torch.isfinite(sample).all():
                    raise NonFiniteStep(non_finite_step_message(scheduler, t, step))
                raise ValueError(f"the guided prediction holds NaN or inf at step {step} (timestep {t.item()}).")
        else:
            self.scheduler = scheduler
            self.verdicts.append(torch.isfinite(x).all())
            self.places.append((step, True))

    def finish(self, timesteps: torch.Tensor) -> None:
        if self.verdicts:
            verdicts = torch.stack(self.verdicts).cpu()  # one host sync per run
            if not bool(verdicts.all()):
                step, of_step = self.places[int((~verdicts).nonzero()[0, 0])]
                if of_step:
                    raise NonFiniteStep(non_finite_step_message(self.scheduler, timesteps[step], step))
                raise ValueError(_model_message(step, timesteps[step]))


def _model_message(step: int, t: torch.Tensor) -> str:
    return (f"model_fn returned NaN or inf at step {step} (timestep {t.item()}): the model's output, from a finite "
            "state.")


def _model_conditions(c: torch.Tensor, mask: torch.Tensor, batch_size: int, per_sample: bool) -> torch.Tensor:
    """The conditions of the ``mask``-ed segments of every batch element, (B * K_mask, *S), batch-major like x."""
    if per_sample:  # (B, K, *S)
        return c[:, mask].flatten(0, 1)
    return c[mask].unsqueeze(0).expand((batch_size,) + c[mask].shape).flatten(0, 1)


def _arity(fn: Callable) -> int:
    """How many positional arguments ``fn`` takes (1 for a callable whose signature cannot be read)."""
    try:
        parameters = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return 1
    kinds = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    if any(p.kind == inspect.Parameter.VAR_POSITIONAL for p in parameters):
        return 2
    return sum(p.kind in kinds for p in parameters)


def _with_t(fn: Callable, t: torch.Tensor, x0: torch.Tensor) -> torch.Tensor:
    return fn(x0, t)


def _as_prediction(out) -> torch.Tensor:
    """A ``model_fn`` return as the prediction: a tensor, an output's ``.sample`` or a tuple's first element."""
    if isinstance(out, torch.Tensor):
        return out
    sample = getattr(out, "sample", None)
    if isinstance(sample, torch.Tensor):
        return sample
    if isinstance(out, (tuple, list)) and out and isinstance(out[0], torch.Tensor):
        return out[0]
    if isinstance(out, (tuple, list)):
        got = f"a {type(out).__name__} of ({', '.join(type(v).__name__ for v in out)})"
    else:
        got = f"a {type(out).__name__}" + (" with a non-tensor `.sample`" if sample is not None else "")
    raise TypeError("model_fn must return the prediction shaped like x (N, L, *F) as a tensor, an output with a "
                    "`.sample` tensor (diffusers' UNet2DOutput) or a tuple whose first element is that tensor "
                    f"(return_dict=False); got {got}.")


def _check_guidance(guidance: TransitionGuidance | None, scheduler) -> TransitionGuidance:
    """The guidance (default :class:`ControlEnergyGuidance`), refused if it is not one or cannot step ``scheduler``."""
    guidance = ControlEnergyGuidance() if guidance is None else guidance
    if not isinstance(guidance, TransitionGuidance):
        raise TypeError("`guidance` must be a ControlEnergyGuidance or ScheduleGuidance, "
                        f"got {type(guidance).__name__}.")
    guidance.check_scheduler(scheduler)
    return guidance


def _check_counts(null, num_segments, batch_size, num_inference_steps, eta) -> tuple[int, int, int]:
    """``(K, B, N)`` after refusing a missing null or segment count, K < 2, B < 1, N < 1 and eta < 0."""
    if null is None or num_segments is None:
        raise ValueError("`null` (the unconditional condition) and `num_segments` are required.")
    K, B, N = int(num_segments), int(batch_size), int(num_inference_steps)
    if K < 2:
        raise ValueError(f"`num_segments` must be >= 2 (source and target), got {num_segments}.")
    if B < 1:
        raise ValueError(f"`batch_size` must be >= 1, got {batch_size}.")
    if N < 1:
        raise ValueError(f"`num_inference_steps` must be >= 1, got {num_inference_steps}.")
    if not eta >= 0:
        raise ValueError(f"`eta` must be >= 0, got {eta}.")
    return K, B, N


def _feature_shape(feature_dim, latents: torch.Tensor | None = None) -> tuple[int, ...]:
    """The trailing feature shape F: ``feature_dim`` checked, or the latents' ``shape[3:]`` when it is None."""
    if feature_dim is None:
        if latents is None:
            raise ValueError("`feature_dim` is required: the trailing feature shape F of a frame (an int, a tuple, "
                             "or () for scalar frames), e.g. feature_dim=D for segments (L, D); sample() infers "
                             "it from `latents` (B, K, L, *F) when they are given.")
        return tuple(latents.shape[3:])
    shape = (int(feature_dim),) if isinstance(feature_dim, int) else tuple(int(d) for d in feature_dim)
    if any(d < 1 for d in shape):
        raise ValueError(f"`feature_dim` entries must be >= 1, got {feature_dim}.")
    return shape


def _randn(shape, generator: torch.Generator | None, like: torch.Tensor) -> torch.Tensor:
    """Standard normal noise drawn on the generator's device, moved to ``like``'s device and dtype."""
    gen_device = generator.device if generator is not None else like.device
    noise = torch.randn(shape, generator=generator, device=gen_device, dtype=like.dtype)
    return _to_device(noise, like.device)  # from a host generator: a copy that does not wait for the device
