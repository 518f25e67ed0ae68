"""Guidance objects: how the per-segment mixing weights of a long-range transition are chosen.

:class:`ControlEnergyGuidance` (M-DPA) picks the weights at every denoising step by minimising the
control energy plus boundary costs of :class:`~dpa_guidance.energy.MixingProblem`;
:class:`ScheduleGuidance` holds them on a heuristic schedule (linear, sigmoid, sine, cosine) and records
the same energy, overlap cost and objective, so both are compared on one footing.

Both are diffusers guiders (``BaseGuidance`` subclasses): their configuration lives in ``self.config``
and round-trips through ``save_pretrained`` / ``from_pretrained``. They run in two ways:

- inside :class:`~dpa_guidance.sampling.LongRangeSampler` (the one-call path), or
- in a user's own loop, driven the way diffusers' modular pipelines drive guiders. A guider never
  gets the latents, the scheduler or the segment layout from diffusers, so this package adds an
  explicit extension (the three ``set_*`` calls)::

      guider.set_scheduler(scheduler, prediction_type="epsilon", eta=0.0)   # once
      guider.set_layout(num_segments=K, segment_length=L, overlap=o)        # once
      scheduler.set_timesteps(N)
      for i, t in enumerate(scheduler.timesteps):
          guider.set_state(i, len(scheduler.timesteps), t, latents=x)       # x: (B, K, L, *F)
          batches = guider.prepare_inputs({"class_labels": (source, target, null)})
          for batch in batches:                                             # source, target, uncond
              guider.prepare_models(model)
              batch.noise_pred = denoise_segments(x, t, batch.class_labels)  # (B, K, L, *F)
              guider.cleanup_models(model)
          out = guider(batches)                                             # stitched mixed prediction
          x = guider.stitch(guarded_step(scheduler, out.pred, t, out.sample).prev_sample)  # hard state constraint

  (``dpa_guidance.guarded_step`` is ``scheduler.step`` without DDIM's float32 NaN at eta > 0,
  :mod:`dpa_guidance.scheduler_step`; ``scheduler.step`` itself works the same elsewhere.)

  ``denoise_segments`` is the loop's own callable (examples/diffusers_guider.py): it takes the whole latents
  (B, K, L, *F) and one condition, and returns the native prediction shaped like them, reshaping for the
  network itself. It is not the sampler's ``model_fn(x, t, cond)`` (:mod:`dpa_guidance.sampling`), which gets
  flattened segments (N, L, *F) with one condition per row; the guider never calls either.

  ``out.sample`` is the state to step from: ``x`` itself with ``mixing="cfg"`` (so ``scheduler.step(pred,
  t, x)`` stays right), CFG++'s virtual state with ``mixing="cfg++"`` (:mod:`dpa_guidance.cfgpp`).
  ``guider.history`` then holds the weights, energy, overlap cost and objective of every step
  (``guider.records()`` stacks them). A stochastic step takes the same stitched noise for every
  segment where the scheduler accepts it (``variance_noise=guider.stitch(noise)``); the state
  constraint alone keeps the overlaps otherwise (DDPM). A timeline through more than two domains
  (:mod:`dpa_guidance.timeline`) passes per-segment conditions and its pins::

      conds = segment_conditions(null, K, timeline=[(c0, 0), (c1, 3), (c2, K - 1)])
      guider.set_layout(num_segments=K, segment_length=L, overlap=o, pins=conds.pins)
      batches = guider.prepare_inputs({"class_labels": (conds.source, conds.target, conds.null)})  # (K, *S)

diffusers (0.42) logs "Guiders are currently an experimental feature" on every guider construction,
including ``from_pretrained`` and ``new()``; sweeps build many guiders, so the warning is silenced
around our own ``BaseGuidance.__init__`` call only (:func:`_quiet_experimental_warning`). The guider API
this module relies on is checked at import (:func:`check_guider_api`).
"""

from __future__ import annotations

import contextlib
import inspect
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib.metadata import version
from typing import TYPE_CHECKING

import torch
from diffusers.configuration_utils import register_to_config
from diffusers.guiders.guider_utils import BaseGuidance, GuiderOutput

from .cfgpp import cfgpp_step_inputs, check_mixing
from .conversions import NoiseLevel, StepLevels, from_x0, resolve_prediction_type, scheduler_levels
from .critic import CriticFn, critic_linear_term, discriminator_guidance
from .energy import (
    DEFAULT_PINS,
    ENERGY_WEIGHTINGS,
    ROOT_ALIGNMENTS,
    MixingProblem,
    _to_device,
    normalize_pins,
    step_energy_scale,
)
from .schedules import Schedule, apply_schedule, check_guidance_scale, get_schedule, guidance_scale_at, schedule_name
from .solvers import initial_weights, order_pairs, solve_adam, solve_exact
from .stitching import DEFAULT_BLEND_WINDOW, DEFAULT_STITCHING, check_stitching, stitch_overlaps
from .timeline import resolve_positions, segment_positions

if TYPE_CHECKING:
    from diffusers.modular_pipelines.modular_pipeline import BlockState

SOLVERS = ("exact", "adam")
INITS = ("ramp", "constant", "uniform")
ORDERS = ("none", "increasing")
DEFAULT_ENERGY_WEIGHTING = "ddim"
CUSTOM_SCHEDULE_PREFIX = "custom:"
TESTED_DIFFUSERS = "diffusers>=0.42,<0.43"
GUIDER_METHODS = ("set_state", "get_state", "prepare_models", "cleanup_models", "_prepare_batch",
                  "_prepare_batch_from_block_state", "__call__", "new", "from_pretrained", "save_pretrained")
SET_STATE_ARGUMENTS = ("step", "num_inference_steps", "timestep")


def check_guider_api(base: type = BaseGuidance) -> None:
    """Raise ImportError if diffusers' ``BaseGuidance`` lacks what these guiders rely on (tested: 0.42)."""
    problems = [f"`{name}` is missing" for name in GUIDER_METHODS if not callable(getattr(base, name, None))]
    if not isinstance(getattr(base, "_identifier_key", None), str):
        problems.append("`_identifier_key` is missing")
    if callable(getattr(base, "set_state", None)):
        arguments = tuple(inspect.signature(base.set_state).parameters)[1:4]
        if arguments != SET_STATE_ARGUMENTS:
            problems.append(f"`set_state` takes {arguments}, expected {SET_STATE_ARGUMENTS}")
    if problems:
        raise ImportError(f"diffusers {version('diffusers')} has a different guider API than dpa-guidance was "
                          f"tested with ({TESTED_DIFFUSERS}): {'; '.join(problems)}.")


check_guider_api()


@contextlib.contextmanager
def _quiet_experimental_warning():
    """Silence diffusers' "guiders are experimental" warning, logged on every guider construction.

    The warning says the guider API may change; :func:`check_guider_api` turns such a change into an
    ImportError instead, so the per-construction log line adds nothing here.
    """
    logger = logging.getLogger("diffusers.guiders.guider_utils")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


@dataclass(frozen=True)
class SegmentLayout:
    """How a long sequence is cut: K segments of L frames, consecutive ones sharing ``overlap`` frames."""

    num_segments: int
    segment_length: int
    overlap: int = 0
    root_channels: tuple[int, ...] = ()
    pins: dict[int, float] | None = None  # None: DEFAULT_PINS; a timeline's: timeline_pins

    def __post_init__(self) -> None:
        if self.num_segments < 2:
            raise ValueError(f"`num_segments` must be >= 2 (source and target), got {self.num_segments}.")
        if not 0 <= self.overlap < self.segment_length:
            raise ValueError(f"`overlap` must satisfy 0 <= overlap < segment_length={self.segment_length}, "
                             f"got {self.overlap}.")
        if self.pins is not None:
            segment_positions(self.pins, self.num_segments)  # refuses pins that do not cut intervals
            object.__setattr__(self, "pins", normalize_pins(self.pins, self.num_segments))


@dataclass
class StepRecord:
    """What one step's mix chose and cost; :class:`LongRangeSampler` and the guider record the same."""

    weights: torch.Tensor  # (B, K)
    energy: torch.Tensor  # (B,) float64 raw control energy (c_t = 1)
    overlap_cost: torch.Tensor  # (B,) float64
    objective: torch.Tensor  # (B,) float64 J with the step's c_t
    energy_scale: torch.Tensor  # (B,) c_t
    guidance_scale: float
    timestep: torch.Tensor
    diagnostics: dict = field(default_factory=dict)


class TransitionGuiderOutput(GuiderOutput):
    """diffusers' ``GuiderOutput`` plus ``sample``, the state ``scheduler.step`` starts from (cfg++: virtual)."""

    sample: torch.Tensor


def stack_records(records: Sequence[StepRecord]) -> dict:
    """Per-step records stacked over the steps, keyed like :class:`~dpa_guidance.sampling.SampleResult`."""
    if not records:
        raise ValueError("no steps recorded yet: run at least one guided step.")
    return {
        "weights": torch.stack([r.weights for r in records]),
        "energy": torch.stack([r.energy for r in records]),
        "overlap_cost": torch.stack([r.overlap_cost for r in records]),
        "objective": torch.stack([r.objective for r in records]),
        "energy_scale": torch.stack([r.energy_scale for r in records]),
        "guidance_scale": torch.tensor([r.guidance_scale for r in records], dtype=torch.float64),
        "timesteps": torch.stack([torch.as_tensor(r.timestep).detach().cpu() for r in records]),
        "diagnostics": [r.diagnostics for r in records],
    }


def fill_unused(source: torch.Tensor, target: torch.Tensor, need_source: torch.Tensor,
                need_target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Copy the other prediction where one is not needed (weight 1: no source term; weight 0: no target).

    New tensors; ``need_*`` are (K,) bool masks on the predictions' device.
    """
    trailing = (1,) * (source.dim() - 2)
    source = torch.where(need_source.reshape((-1,) + trailing), source, target)
    target = torch.where(need_target.reshape((-1,) + trailing), target, source)
    return source, target


class TransitionGuidance(BaseGuidance):
    """Shared base: builds the step's mixing problem and mixes the three predictions with chosen weights.

    Subclasses implement :meth:`choose_weights` and :meth:`required_predictions`. ``pins`` arguments are
    ``{segment: weight}`` (default ``DEFAULT_PINS``; a timeline's from :func:`~dpa_guidance.timeline.timeline_pins`).
    ``positions`` arguments (K,) place each segment in [0, 1] for the ramp init, the prior's reference and the
    schedules (default :func:`~dpa_guidance.timeline.segment_positions` of the pins; a streamed window gives
    its slice of the global positions, :meth:`~dpa_guidance.sampling.LongRangeSampler.stream`).
    """

    _input_predictions = ["pred_cond_source", "pred_cond_target", "pred_uncond"]

    def register_to_config(self, **kwargs) -> None:
        """The configuration, without the ``_use_default_values`` record that diffusers' decorator adds.

        diffusers lists every argument not given *by keyword* there (positional ones included) and
        ``from_config`` then drops them for the defaults: ``ScheduleGuidance("cosine")`` came back as Sine and
        ``ControlEnergyGuidance(3.0)`` with scale 2, through ``from_config``,
        ``ComponentSpec.from_component(g).create()`` and ``new()`` alike. A guider's configuration is every
        argument's value, so all of it is kept.
        """
        kwargs.pop("_use_default_values", None)
        super().register_to_config(**kwargs)

    def __init__(self, guidance_scale, lam, energy_weight, energy_weighting, root_alignment, start, stop, enabled,
                 mixing="cfg", stitching=DEFAULT_STITCHING, blend_window=DEFAULT_BLEND_WINDOW, junction_weight=0.0,
                 junction_order=1):
        with _quiet_experimental_warning():
            super().__init__(start=start, stop=stop, enabled=enabled)
        check_guidance_scale(guidance_scale)
        _check_nonnegative(lam=lam, energy_weight=energy_weight, junction_weight=junction_weight)
        _check_choice("energy_weighting", energy_weighting, ENERGY_WEIGHTINGS)
        _check_choice("root_alignment", root_alignment, ROOT_ALIGNMENTS)
        check_stitching(stitching, blend_window)
        _check_choice("junction_order", junction_order, (1, 2))
        check_mixing(mixing)
        # Run-time state of a user-driven loop (not config): see set_scheduler / set_layout / set_state.
        self._scheduler = None
        self._prediction_type: str | None = None
        self._eta = 0.0
        self._layout: SegmentLayout | None = None
        self._latents: torch.Tensor | None = None
        self._generator: torch.Generator | None = None
        self.history: list[StepRecord] = []

    # -------------------------------------------------------------------- per-step building blocks
    def guidance_scale_at(self, step: int, num_steps: int, level: NoiseLevel | None = None) -> float:
        """The CFG weight ``s`` of this step (constant or the named per-step schedule); 1 outside the interval.

        ``guidance_interval`` (Kynkaanniemi et al. 2024): guidance only where the noise level ``sigma / alpha`` of
        ``level`` lies in ``[lo, hi]``; elsewhere ``s = 1``, the plain convex mix of the source and the target.
        """
        interval = self.config.get("guidance_interval")
        if interval is not None and level is not None:
            alpha, sigma = (float(torch.as_tensor(v).reshape(-1)[0]) for v in (level.alpha, level.sigma))
            noise = sigma / alpha if alpha > 0 else math.inf
            if not float(interval[0]) <= noise <= float(interval[1]):
                return 1.0
        return guidance_scale_at(self.config.guidance_scale, step, num_steps)

    def energy_scale(self, level: NoiseLevel, level_next: NoiseLevel, noise_std=0.0) -> torch.Tensor:
        """The step's ``c_t`` for the configured ``energy_weighting``."""
        return step_energy_scale(self.config.energy_weighting, level, level_next, noise_std)

    def build_problem(self, x_t, uncond, source, target, *, prediction_type, overlap, root_channels=(),
                      guidance_scale, alpha_bar=None, sigma=None, energy_scale=1.0, pins=None,
                      positions=None, stitching=None, blend_window=None, check_finite=True) -> MixingProblem:
        """The :class:`MixingProblem` of one step with this guidance's weights of the objective.

        ``positions`` (K,) place the segments for the prior's reference weights (default: from ``pins``).
        ``stitching`` and ``blend_window`` replace the configured ones when given (a sampler's own).
        """
        pins = DEFAULT_PINS if pins is None else pins
        return MixingProblem(
            x_t, uncond, source, target, alpha_bar=alpha_bar, sigma=sigma, prediction_type=prediction_type,
            guidance_scale=guidance_scale, overlap=overlap, lam=self.config.lam,
            energy_weight=self.config.energy_weight, energy_scale=energy_scale,
            pins=pins, root_channels=root_channels, root_alignment=self.config.root_alignment,
            stitching=stitching or self.config.stitching, blend_window=blend_window or self.config.blend_window,
            junction_weight=self.config.junction_weight, junction_order=self.config.junction_order,
            check_finite=check_finite, **self._problem_options(pins, x_t.shape[1], positions),
        )

    def _problem_options(self, pins, num_segments, positions) -> dict:
        return {}

    def in_interval(self, step: int, num_steps: int) -> bool:
        """Whether ``step`` lies in the ``[start, stop)`` fraction of the steps where weights are optimised."""
        return int(self.config.start * num_steps) <= step < int(self.config.stop * num_steps)

    def choose_weights(self, problem: MixingProblem, *, step: int, num_steps: int,
                       previous: torch.Tensor | None = None, generator: torch.Generator | None = None,
                       positions: torch.Tensor | None = None, critic: tuple | None = None):
        """Return ``(w (B, K), diagnostics dict)`` for this step; ``critic`` is ``(critic_fn, timestep)`` or None."""
        raise NotImplementedError

    def critic_mix(self, mixed: torch.Tensor, problem: MixingProblem, levels: StepLevels, critic_fn: CriticFn,
                   timestep: torch.Tensor) -> torch.Tensor:
        """The mixed prediction after the critic's own correction (none here: M-DPA's acts through the weights)."""
        return mixed

    def mix(self, x_t: torch.Tensor, uncond: torch.Tensor, source: torch.Tensor, target: torch.Tensor, *,
            levels: StepLevels, prediction_type: str, overlap: int, root_channels: Sequence[int] = (),
            step: int, num_steps: int, timestep: torch.Tensor, previous: torch.Tensor | None = None,
            generator: torch.Generator | None = None, pins: Mapping[int, float] | None = None,
            positions: torch.Tensor | None = None, stitching: str | None = None,
            blend_window: str | None = None, prepared: bool = False,
            critic_fn: CriticFn | None = None) -> tuple[torch.Tensor, MixingProblem, StepRecord]:
        """One step's mix, shared by the sampler and the guider: choose w, return the stitched P(w).

        Tensors are (B, K, L, *F); entries that :meth:`required_predictions` marks unneeded may hold
        anything. ``stitching`` / ``blend_window`` replace the configured ones when given. ``prepared``: the
        predictions are known finite and their unneeded entries already hold the other prediction
        (:func:`fill_unused`), as :class:`~dpa_guidance.sampling.LongRangeSampler` lays them out; neither is
        done again. Returns the stitched native prediction, the step's problem and its record.

        The records come from what the step has: the solver's inner products, or one pass over P(w); the only
        host sync on an accelerator is the exact or Adam solver's (`MixingProblem._host_system`).
        """
        if not prepared:
            masks = self.required_predictions(x_t.shape[1], pins, positions)
            need_source, need_target = (m.to(x_t.device) for m in masks)
            source, target = fill_unused(source, target, need_source, need_target)
        s = self.guidance_scale_at(step, num_steps, levels.level)
        c_t = self.energy_scale(levels.level, levels.level_next, levels.noise_std).expand(x_t.shape[0])
        problem = self.build_problem(
            x_t, uncond, source, target, prediction_type=prediction_type, overlap=overlap,
            root_channels=root_channels, guidance_scale=s, alpha_bar=levels.alpha_bar, sigma=levels.sigma,
            energy_scale=c_t, pins=pins, positions=positions, stitching=stitching, blend_window=blend_window,
            check_finite=not prepared,
        )
        critic = None if critic_fn is None or self.config.get("critic_scale", 0.0) == 0 else (critic_fn, timestep)
        w, diagnostics = self.choose_weights(problem, step=step, num_steps=num_steps, previous=previous,
                                             generator=generator, positions=positions, critic=critic)
        mixed = problem.mixed(w)
        energy, overlap_cost, objective = problem.evaluate(w, mixed)
        if critic is not None:
            mixed = self.critic_mix(mixed, problem, levels, *critic)
        prediction = problem.stitch_(mixed)  # copy: P_k+1[:o] <- P_k[L-o:]; else their windowed mean
        # E and C are sums of squares; their Gram-form evaluation can round a hair below 0.
        record = StepRecord(w, energy.clamp_min(0), overlap_cost.clamp_min(0), objective, c_t, s, timestep,
                            diagnostics)
        return prediction, problem, record

    def step_inputs(self, prediction: torch.Tensor, problem: MixingProblem) -> tuple[torch.Tensor, torch.Tensor]:
        """``(model_output, sample)`` for ``scheduler.step``: ``(P, x_t)`` for cfg, CFG++'s virtual state for cfg++."""
        if self.config.mixing == "cfg":
            return prediction, problem.x_t
        uncond = stitch_overlaps(problem.uncond, problem.overlap, problem.stitching, problem.blend_window)
        return cfgpp_step_inputs(prediction, uncond, problem.x_t, problem.prediction_type, problem.level)

    def check_scheduler(self, scheduler) -> None:
        """Refuse a scheduler the configured ``mixing`` cannot step (CFG++: DDIM and DDPM only)."""
        check_mixing(self.config.mixing, scheduler)

    def required_predictions(self, num_segments: int, pins: Mapping[int, float] | None = None,
                             positions: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(K,) bool masks of the segments that need the source and the target call."""
        raise NotImplementedError

    # ------------------------------------------------------------------------------ diffusers API
    def set_scheduler(self, scheduler, prediction_type: str | None = None, eta: float = 0.0) -> None:
        """Extension: the scheduler the loop steps with, the model's prediction type and DDIM's ``eta``.

        ``prediction_type`` defaults to the scheduler's (a mismatch is refused); ``eta`` enters ``c_t``.
        The loop must step all segments in one ``scheduler.step`` call per denoising step (stateful
        schedulers such as DPM-Solver multistep keep one history for the whole latent).
        """
        self._prediction_type = resolve_prediction_type(scheduler, prediction_type)
        self.check_scheduler(scheduler)
        if not float(eta) >= 0:
            raise ValueError(f"`eta` must be >= 0, got {eta}.")
        self._scheduler, self._eta = scheduler, float(eta)

    def set_layout(self, num_segments: int, segment_length: int, overlap: int = 0,
                   root_channels: Sequence[int] = (), pins: Mapping[int, float] | None = None) -> None:
        """Extension: the segment layout of the latents (K segments of L frames sharing ``overlap``).

        ``pins`` are a timeline's (``segment_conditions(..., timeline=...).pins``); default source and target.
        """
        self._layout = SegmentLayout(int(num_segments), int(segment_length), int(overlap),
                                     tuple(int(c) for c in root_channels), pins)

    def set_state(self, step: int, num_inference_steps: int, timestep: torch.Tensor,
                  latents: torch.Tensor | None = None, generator: torch.Generator | None = None) -> None:
        """Set the per-step state of diffusers plus the extension's ``latents`` x_t (B, K, L, *F).

        ``generator`` draws ``init="uniform"`` weights; step 0 starts a new run (:meth:`reset`).
        """
        super().set_state(step, num_inference_steps, timestep)
        if step == 0:
            self.reset()
        self._latents, self._generator = latents, generator

    def reset(self) -> None:
        """Forget the recorded steps (and the previous weights of ``warm_start``)."""
        self.history = []

    def get_state(self) -> dict:
        """The state of diffusers plus the extension's (shown in ``repr``)."""
        return {**super().get_state(), "prediction_type": self._prediction_type, "layout": self._layout,
                "recorded_steps": len(self.history)}

    def prepare_inputs(self, data: dict) -> list[BlockState]:
        """One ``BlockState`` per prediction (source, target, unconditional), as diffusers' CFG does.

        Tuple values must be ``(source, target, uncond)`` triples; tensors are shared by all three.
        """
        _check_triples(data, "data")
        return [self._prepare_batch(data, i, name) for i, name in enumerate(self._input_predictions)]

    def prepare_inputs_from_block_state(self, data: BlockState, input_fields: dict) -> list[BlockState]:
        """As :meth:`prepare_inputs`, reading ``input_fields`` (names or name triples) from a BlockState."""
        _check_triples(input_fields, "input_fields")
        return [self._prepare_batch_from_block_state(input_fields, data, i, name)
                for i, name in enumerate(self._input_predictions)]

    def forward(self, pred_cond_source: torch.Tensor, pred_cond_target: torch.Tensor,
                pred_uncond: torch.Tensor) -> TransitionGuiderOutput:
        """Mix the three predictions (B, K, L, *F) of the current step; records the step in ``history``.

        Returns ``TransitionGuiderOutput(pred, pred_cond=None, pred_uncond, sample)``: step with
        ``scheduler.step(pred, t, sample)`` (cfg: the stitched mix at ``sample = x_t``).
        """
        x_t, layout = self._run_state()
        for name, pred in (("pred_cond_source", pred_cond_source), ("pred_cond_target", pred_cond_target),
                           ("pred_uncond", pred_uncond)):
            if pred.shape != x_t.shape:
                raise ValueError(f"`{name}` must be shaped like the latents {tuple(x_t.shape)}, "
                                 f"got {tuple(pred.shape)}.")
        prediction, problem, record = self.mix(
            x_t, pred_uncond, pred_cond_source, pred_cond_target,
            levels=scheduler_levels(self._scheduler, self._step, self._eta), prediction_type=self._prediction_type,
            overlap=layout.overlap, root_channels=layout.root_channels, step=self._step,
            num_steps=self._num_inference_steps, timestep=self._timestep,
            previous=self.history[-1].weights if self.history else None, generator=self._generator,
            pins=layout.pins,
        )
        self.history.append(record)
        model_output, sample = self.step_inputs(prediction, problem)
        return TransitionGuiderOutput(pred=model_output, pred_cond=None, pred_uncond=pred_uncond, sample=sample)

    def stitch(self, x: torch.Tensor) -> torch.Tensor:
        """The hard continuity constraint ``x_k+1[:o] <- x_k[L-o:]`` of the layout (states, noise)."""
        if self._layout is None:
            raise ValueError("call `set_layout(num_segments, segment_length, overlap)` first.")
        return stitch_overlaps(x, self._layout.overlap)

    def records(self) -> dict:
        """The recorded steps stacked: weights (steps, B, K), energy, overlap_cost, objective (steps, B), ..."""
        return stack_records(self.history)

    def _run_state(self) -> tuple[torch.Tensor, SegmentLayout]:
        """The latents and layout of the current step, checked against each other and the scheduler."""
        if self._scheduler is None:
            raise ValueError("call `set_scheduler(scheduler, prediction_type=..., eta=...)` before guiding.")
        if self._layout is None:
            raise ValueError("call `set_layout(num_segments, segment_length, overlap)` before guiding.")
        if self._latents is None or self._step is None:
            raise ValueError("call `set_state(step, num_inference_steps, timestep, latents=x_t)` every step.")
        x_t, layout = self._latents, self._layout
        if x_t.dim() < 3 or tuple(x_t.shape[1:3]) != (layout.num_segments, layout.segment_length):
            raise ValueError(f"`latents` must be (batch, {layout.num_segments} segments, {layout.segment_length} "
                             f"frames, *features), got {tuple(x_t.shape)}.")
        timesteps = self._scheduler.timesteps
        if len(timesteps) != self._num_inference_steps or float(self._timestep) != float(timesteps[self._step]):
            raise ValueError(f"`set_state(step={self._step}, num_inference_steps={self._num_inference_steps}, "
                             f"timestep={self._timestep})` does not match the scheduler's timesteps; call "
                             "`scheduler.set_timesteps(num_inference_steps)` and pass `scheduler.timesteps[step]`.")
        return x_t, layout

    @property
    def is_conditional(self) -> bool:
        """Always conditional: the mix needs the source, target and unconditional predictions."""
        return True

    @property
    def num_conditions(self) -> int:
        """Three predictions per step: source, target, unconditional."""
        return 3

    def new(self, **kwargs) -> TransitionGuidance:
        """A copy with the given configuration entries changed (diffusers' ``new``).

        diffusers rebuilds from the config and drops entries it marks as defaults, which includes every argument
        given positionally (``ScheduleGuidance("linear").new()`` came back as ``"sine"``); this builds from the
        whole configuration instead.
        """
        return type(self)(**{**self._init_arguments(), **kwargs})

    def _init_arguments(self) -> dict:
        return {key: value for key, value in self.config.items() if not key.startswith("_")}

    def save_pretrained(self, save_directory, *args, **kwargs):
        """Save ``guider_config.json``; refused for a custom callable that a config cannot hold."""
        for key, value in self.config.items():
            if isinstance(value, str) and value.startswith(CUSTOM_SCHEDULE_PREFIX):
                raise ValueError(f"`{key}` is a custom callable ({value[len(CUSTOM_SCHEDULE_PREFIX):]}) and "
                                 "cannot be saved; use a named schedule to save this guider.")
        return super().save_pretrained(save_directory, *args, **kwargs)


class ControlEnergyGuidance(TransitionGuidance):
    r"""M-DPA: per-step mixing weights that minimise control energy plus boundary costs.

    At each denoising step the weight ``w_k`` of every segment solves ``min_w J(w)`` (paper Eq. 8;
    docs/method.md), with the first segment pinned to the source and the last to the target.

    Everyday knobs: ``guidance_scale``, ``lam``, ``trust_region`` and ``stitching`` (``"crossfade"`` for seamless
    output). Advanced: the rest, below (docs/method.md, "The knobs").

    Args:
        guidance_scale: CFG weight ``s``, or the name of a per-step scale (`register_guidance_scale`).
        lam: weight of the overlap cost.
        energy_weight: weight of the control energy.
        energy_weighting: ``c_t`` of the energy: ``"none"``, ``"ddim"`` (default; squared DDIM-mean
            coefficient of the control, keeps energy and overlap cost on one scale over the whole
            schedule where ``"none"`` follows the SNR over ~11 orders of magnitude) or ``"kl"``.
        solver: ``"exact"`` (box QP, no model call) or ``"adam"`` (the paper's 20 steps).
        trust_region: radius around the initial weights for ``"exact"``; ``None``: the whole box.
        init: ``"ramp"`` (linear 0..1; along a timeline 0..1 within each interval between waypoints),
            ``"constant"`` (0.5) or ``"uniform"`` (random); pinned weights are always at their pins.
        warm_start: start each step from the previous step's solution instead of ``init``.
        bounds: box of the weights.
        reference_schedule: ``w_ref`` of the prior (a schedule name).
        root_alignment: ``"cost"`` or ``"shift"`` (see :class:`MixingProblem`).
        pin_weight: ``None`` for hard pins, else the soft-pin weight.
        prior_weight: weight of ``sum_k (w_k - w_ref_k)^2``.
        adam_steps, adam_lr: the Adam solver's settings.
        start, stop: fractions of the steps between which weights are optimised (outside: ``init``).
        enabled: diffusers' switch; a disabled guider keeps the initial weights.
        mixing: the update rule, ``"cfg"`` (default: the scheduler steps with P) or ``"cfg++"`` (x0 from P,
            re-noising with the unconditional eps; DDIM and DDPM only; see :mod:`dpa_guidance.cfgpp`).
        stitching: how the mixed predictions agree on the overlaps (`dpa_guidance.stitching`): ``"crossfade"``
            (default, `dpa_guidance.stitching.DEFAULT_STITCHING`: k's weight falls from 1 to 0 across the overlap,
            no jump where a segment's own frames resume), ``"average"`` (their mean) or ``"copy"`` (EDGE's and the
            paper's: segment k's tail overwrites k+1's head, a jolt at every seam). The guidance alone decides it:
            the sampler stitches with it. The states and the noise are copied either way.
        blend_window: the crossfade's ramp, ``"cosine"`` (default, raised cosine) or ``"linear"``.
        junction_weight: weight of the junction cost (consecutive segments' x0 move alike across their overlap;
            :class:`MixingProblem`); 0: none.
        junction_order: 1 (velocity) or 2 (velocity and acceleration) in the junction cost.
        critic_scale: weight of the critic's log density ratio in J (0: none): to first order in the weights a
            linear term (:func:`dpa_guidance.critic.critic_linear_term`) around the step's initial weights, so the
            exact solver stays exact; the critic is the sampler's ``critic_fn``.
        guidance_interval: ``(lo, hi)`` noise levels ``sigma / alpha`` within which the CFG weight applies
            (elsewhere ``s = 1``); None (default): every step.
        order: ``"none"`` (default) or ``"increasing"``: the weights never fall along the sequence,
            ``w_k <= w_{k+1}`` within each interval between waypoints (the paper's progressive transformation),
            so the motion never turns back toward the source; solved exactly (``solver="exact"``, ``init``
            ``"ramp"`` or ``"constant"``).
    """

    @register_to_config
    def __init__(
        self,
        guidance_scale: float | str = 2.0,
        lam: float = 1.0,
        energy_weight: float = 1.0,
        energy_weighting: str = DEFAULT_ENERGY_WEIGHTING,
        solver: str = "exact",
        trust_region: float | None = 0.2,
        init: str = "ramp",
        warm_start: bool = False,
        bounds: tuple[float, float] = (0.0, 1.0),
        reference_schedule: str = "linear",
        root_alignment: str = "cost",
        pin_weight: float | None = None,
        prior_weight: float = 0.0,
        adam_steps: int = 20,
        adam_lr: float = 0.01,
        start: float = 0.0,
        stop: float = 1.0,
        enabled: bool = True,
        mixing: str = "cfg",
        stitching: str = DEFAULT_STITCHING,
        blend_window: str = DEFAULT_BLEND_WINDOW,
        junction_weight: float = 0.0,
        junction_order: int = 1,
        order: str = "none",
        critic_scale: float = 0.0,
        guidance_interval: tuple[float, float] | None = None,
    ):
        super().__init__(guidance_scale, lam, energy_weight, energy_weighting, root_alignment, start, stop, enabled,
                         mixing, stitching, blend_window, junction_weight, junction_order)
        check_realism(critic_scale, guidance_interval)
        _check_choice("solver", solver, SOLVERS)
        _check_choice("init", init, INITS)
        _check_choice("order", order, ORDERS)
        if order == "increasing" and (solver != "exact" or init == "uniform"):
            raise ValueError(f"`order='increasing'` is solved by `solver='exact'` from an ordered start (`init` "
                             f"'ramp' or 'constant'), got solver={solver!r}, init={init!r}.")
        get_schedule(reference_schedule)
        _check_nonnegative(prior_weight=prior_weight)
        if pin_weight is not None:
            _check_nonnegative(pin_weight=pin_weight)
        if trust_region is not None and not (math.isfinite(float(trust_region)) and float(trust_region) > 0):
            raise ValueError(f"`trust_region` must be None (the whole box) or a finite number > 0 (a radius in weight "
                             f"units; the weights lie in `bounds`), got {trust_region}.")
        if not (len(bounds) == 2 and float(bounds[0]) < float(bounds[1])):
            raise ValueError(f"`bounds` must be (lower, upper) with lower < upper, got {bounds}.")
        if int(adam_steps) < 0 or not float(adam_lr) > 0:
            raise ValueError(f"`adam_steps` must be >= 0 and `adam_lr` > 0, got {adam_steps}, {adam_lr}.")

    def _problem_options(self, pins, num_segments, positions) -> dict:
        """Soft pins and the prior, whose reference is ``reference_schedule`` at the segments' positions."""
        w_ref = None
        if self.config.prior_weight > 0:
            u = resolve_positions(pins, num_segments, positions, dtype=torch.float64)
            w_ref = apply_schedule(self.config.reference_schedule, u)
        return {"pin_weight": self.config.pin_weight, "prior_weight": self.config.prior_weight, "w_ref": w_ref}

    def init_weights(self, batch_size: int, num_segments: int, generator=None, *,
                     pins: Mapping[int, float] | None = None, positions: torch.Tensor | None = None,
                     **like) -> torch.Tensor:
        """The configured ``init`` as (B, K), before pins are applied (``"ramp"``: the segments' ``positions``)."""
        if self.config.init == "ramp":
            u = resolve_positions(pins, num_segments, positions, **like)
            return u.expand(batch_size, num_segments).clone()
        if self.config.init == "constant":
            return torch.full((batch_size, num_segments), 0.5, **like)
        device = like.get("device")
        gen_device = generator.device if generator is not None else device
        u = torch.rand((batch_size, num_segments), generator=generator, device=gen_device,
                       dtype=like.get("dtype"))
        lo, hi = self.config.bounds
        return (lo + (hi - lo) * u).to(device)

    def choose_weights(self, problem, *, step, num_steps, previous=None, generator=None, positions=None,
                       critic=None):
        """Solve the step's problem from the initial (or previous) weights, the critic's term linearised there."""
        like = dict(dtype=problem.p0.dtype, device="cpu")  # the start point lives on the host, as the solvers do
        if self.config.warm_start and previous is not None:
            init = previous.to(**like)  # on an accelerator: a second host sync per step, with warm_start only
        else:
            init = self.init_weights(problem.batch_size, problem.num_segments, generator, pins=problem.pins,
                                     positions=positions, **like)
        if not (self._enabled and self.in_interval(step, num_steps)):  # _enabled: diffusers' enable()/disable()
            return initial_weights(problem, init, tuple(self.config.bounds)), {"optimised": False}
        bounds = tuple(self.config.bounds)
        if critic is not None:
            start = initial_weights(problem, init, bounds)
            problem.add_linear(critic_linear_term(problem, critic[0], start, critic[1], self.config.critic_scale))
        if self.config.solver == "exact":
            increasing = None
            if self.config.order == "increasing":
                increasing = order_pairs(resolve_positions(problem.pins, problem.num_segments, positions))
            w, info = solve_exact(problem, bounds, self.config.trust_region, init, return_info=True,
                                  increasing=increasing)
        else:
            w, info = solve_adam(problem, bounds, self.config.adam_steps, self.config.adam_lr, init,
                                 return_info=True)
        return w, {"optimised": True, **info}

    def required_predictions(self, num_segments, pins=None, positions=None):
        """Hard pins at 0 need no target call, hard pins at 1 no source call (``positions`` play no part)."""
        need_source = torch.ones(num_segments, dtype=torch.bool)
        need_target = torch.ones(num_segments, dtype=torch.bool)
        if self.config.pin_weight is None:
            for k, value in normalize_pins(DEFAULT_PINS if pins is None else pins, num_segments).items():
                need_source[k] &= value != 1.0
                need_target[k] &= value != 0.0
        return need_source, need_target


class ScheduleGuidance(TransitionGuidance):
    """Heuristic baseline: ``w_k = f(k / (K - 1))`` at every step, recording the same E, C and J.

    Along a timeline the position runs per interval: segment k in ``[s_j, s_{j+1})`` gets
    ``f((k - s_j) / (s_{j+1} - s_j))``, the last segment ``f(1)``.

    Args:
        schedule: a name (``"linear"``, ``"sigmoid"``, ``"sine"``, ``"cosine"``) or a callable
            ``f(u: Tensor[K]) -> Tensor[K]`` (accepted at run time; such a guider cannot be saved).
        guidance_scale, lam, energy_weight, energy_weighting, root_alignment, start, stop, enabled, mixing,
            stitching, blend_window, junction_weight, junction_order, guidance_interval: as in
            :class:`ControlEnergyGuidance` (they only affect what is recorded, and the mix).
        critic_scale: discriminator guidance's weight (0: none): the mix's x0 estimate moves up the critic's
            log density ratio (:func:`dpa_guidance.critic.discriminator_guidance`), the schedules' counterpart of
            M-DPA's critic term.
    """

    @register_to_config
    def __init__(
        self,
        schedule: str | Schedule = "sine",
        guidance_scale: float | str = 2.0,
        lam: float = 1.0,
        energy_weight: float = 1.0,
        energy_weighting: str = DEFAULT_ENERGY_WEIGHTING,
        root_alignment: str = "cost",
        start: float = 0.0,
        stop: float = 1.0,
        enabled: bool = True,
        mixing: str = "cfg",
        stitching: str = DEFAULT_STITCHING,
        blend_window: str = DEFAULT_BLEND_WINDOW,
        junction_weight: float = 0.0,
        junction_order: int = 1,
        critic_scale: float = 0.0,
        guidance_interval: tuple[float, float] | None = None,
    ):
        super().__init__(guidance_scale, lam, energy_weight, energy_weighting, root_alignment, start, stop, enabled,
                         mixing, stitching, blend_window, junction_weight, junction_order)
        check_realism(critic_scale, guidance_interval)
        if isinstance(schedule, str) and schedule.startswith(CUSTOM_SCHEDULE_PREFIX):
            raise ValueError("a custom schedule cannot be restored from a config: pass the callable itself.")
        self._schedule: Callable = get_schedule(schedule)
        name = schedule_name(schedule)
        if name is None:
            name = CUSTOM_SCHEDULE_PREFIX + getattr(schedule, "__qualname__", type(schedule).__name__)
        self.register_to_config(schedule=name)

    def _init_arguments(self) -> dict:
        """The configuration, with a custom schedule's callable in place of its name."""
        arguments = super()._init_arguments()
        if arguments["schedule"].startswith(CUSTOM_SCHEDULE_PREFIX):
            arguments["schedule"] = self._schedule
        return arguments

    def weights(self, num_segments: int, *, pins: Mapping[int, float] | None = None,
                positions: torch.Tensor | None = None, **like) -> torch.Tensor:
        """The schedule's fixed weights (K,) at the segments' ``positions`` (default: per interval of ``pins``)."""
        return apply_schedule(self._schedule, resolve_positions(pins, num_segments, positions, **like))

    def choose_weights(self, problem, *, step, num_steps, previous=None, generator=None, positions=None,
                       critic=None):
        """The fixed schedule, whatever the state (its weights are made once per layout and kept)."""
        key = (problem.num_segments, tuple(sorted(problem.pins.items())),
               None if positions is None else tuple(torch.as_tensor(positions).tolist()), problem.p0.dtype)
        memo = self.__dict__.setdefault("_weights_memo", {})
        if key not in memo:
            if len(memo) >= 64:
                memo.clear()
            memo[key] = self.weights(problem.num_segments, pins=problem.pins, positions=positions,
                                     dtype=problem.p0.dtype)
        w = memo[key].expand(problem.batch_size, -1).contiguous()
        return _to_device(w, problem.p0.device), {"optimised": False}

    def critic_mix(self, mixed, problem, levels, critic_fn, timestep):
        """Discriminator guidance: the mix's x0 estimate moved up the critic, as the prediction the scheduler takes."""
        x0 = problem._to_x0(mixed)
        variance = float(torch.as_tensor(problem.level.sigma).reshape(-1)[0]) ** 2
        guided = discriminator_guidance(x0, critic_fn, timestep, self.config.critic_scale, variance)
        return from_x0(guided, problem.x_t, problem.prediction_type, problem.level)

    def required_predictions(self, num_segments, pins=None, positions=None):
        """Segments at weight 0 need no target call, at weight 1 no source call."""
        w = self.weights(num_segments, pins=pins, positions=positions, dtype=torch.float64)
        return w != 1.0, w != 0.0


def _check_triples(fields: dict, name: str) -> None:
    """Refuse tuple entries that are not (source, target, uncond) triples (diffusers' CFG passes pairs)."""
    for key, value in fields.items():
        if isinstance(value, tuple) and len(value) != 3:
            raise ValueError(f"`{name}[{key!r}]` must be a (source, target, uncond) triple for a three-prediction "
                             f"guider, got a tuple of {len(value)}.")


def check_realism(critic_scale: float, guidance_interval) -> None:
    """Refuse a negative or non-finite ``critic_scale`` and an interval that is not ``(lo, hi)``, ``0 <= lo <= hi``."""
    if not (math.isfinite(float(critic_scale)) and float(critic_scale) >= 0):
        raise ValueError(f"`critic_scale` must be a finite number >= 0, got {critic_scale}.")
    if guidance_interval is not None:
        values = [float(v) for v in guidance_interval]
        if not (len(values) == 2 and 0 <= values[0] <= values[1]):
            raise ValueError("`guidance_interval` must be None or (lo, hi) noise levels sigma / alpha with "
                             f"0 <= lo <= hi, got {guidance_interval}.")


def _check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ValueError(f"`{name}` must be one of {choices}, got {value!r}.")


def _check_nonnegative(**values) -> None:
    for name, value in values.items():
        if not (math.isfinite(float(value)) and float(value) >= 0):
            raise ValueError(f"`{name}` must be a finite number >= 0, got {value}.")
