"""Guidance objects: how the per-segment mixing weights of a long-range transition are chosen.

:class:`ControlEnergyGuidance` (M-DPA) picks the weights at every denoising step by minimising the
control energy plus boundary costs of :class:`~dpa_guidance.energy.MixingProblem`;
:class:`ScheduleGuidance` holds them on a heuristic schedule (linear, sigmoid, sine, cosine) and records
the same energy, overlap cost and objective, so both are compared on one footing.

Both are diffusers guiders (``BaseGuidance`` subclasses): their configuration lives in ``self.config``
and round-trips through ``save_pretrained`` / ``from_pretrained``.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Callable

import torch
from diffusers.configuration_utils import register_to_config
from diffusers.guiders.guider_utils import BaseGuidance

from .conversions import NoiseLevel
from .energy import DEFAULT_PINS, ENERGY_WEIGHTINGS, ROOT_ALIGNMENTS, MixingProblem, step_energy_scale
from .schedules import (
    Schedule,
    check_guidance_scale,
    get_schedule,
    guidance_scale_at,
    schedule_name,
    schedule_weights,
)
from .solvers import initial_weights, solve_adam, solve_exact

SOLVERS = ("exact", "adam")
INITS = ("ramp", "constant", "uniform")
DEFAULT_ENERGY_WEIGHTING = "ddim"
CUSTOM_SCHEDULE_PREFIX = "custom:"


@contextlib.contextmanager
def _quiet_experimental_warning():
    """Silence diffusers' "guiders are experimental" warning, logged on every guider construction."""
    logger = logging.getLogger("diffusers.guiders.guider_utils")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


class TransitionGuidance(BaseGuidance):
    """Shared base: builds the step's mixing problem and mixes the three predictions with chosen weights.

    Subclasses implement :meth:`choose_weights` and :meth:`required_predictions`.
    """

    _input_predictions = ["pred_cond_source", "pred_cond_target", "pred_uncond"]

    def __init__(self, guidance_scale, lam, energy_weight, energy_weighting, root_alignment, start, stop, enabled):
        with _quiet_experimental_warning():
            super().__init__(start=start, stop=stop, enabled=enabled)
        check_guidance_scale(guidance_scale)
        _check_nonnegative(lam=lam, energy_weight=energy_weight)
        _check_choice("energy_weighting", energy_weighting, ENERGY_WEIGHTINGS)
        _check_choice("root_alignment", root_alignment, ROOT_ALIGNMENTS)

    # -------------------------------------------------------------------- per-step building blocks
    def guidance_scale_at(self, step: int, num_steps: int) -> float:
        """The CFG weight ``s`` of this step (constant or the named per-step schedule)."""
        return guidance_scale_at(self.config.guidance_scale, step, num_steps)

    def energy_scale(self, level: NoiseLevel, level_next: NoiseLevel, noise_std=0.0) -> torch.Tensor:
        """The step's ``c_t`` for the configured ``energy_weighting``."""
        return step_energy_scale(self.config.energy_weighting, level, level_next, noise_std)

    def build_problem(self, x_t, uncond, source, target, *, prediction_type, overlap, root_channels=(),
                      guidance_scale, alpha_bar=None, sigma=None, energy_scale=1.0) -> MixingProblem:
        """The :class:`MixingProblem` of one step with this guidance's weights of the objective."""
        return MixingProblem(
            x_t, uncond, source, target, alpha_bar=alpha_bar, sigma=sigma, prediction_type=prediction_type,
            guidance_scale=guidance_scale, overlap=overlap, lam=self.config.lam,
            energy_weight=self.config.energy_weight, energy_scale=energy_scale, root_channels=root_channels,
            root_alignment=self.config.root_alignment, **self._problem_options(),
        )

    def _problem_options(self) -> dict:
        return {"pins": DEFAULT_PINS}

    def in_interval(self, step: int, num_steps: int) -> bool:
        """Whether ``step`` lies in the ``[start, stop)`` fraction of the steps where weights are optimised."""
        return int(self.config.start * num_steps) <= step < int(self.config.stop * num_steps)

    def choose_weights(self, problem: MixingProblem, *, step: int, num_steps: int,
                       previous: torch.Tensor | None = None, generator: torch.Generator | None = None):
        """Return ``(w (B, K), diagnostics dict)`` for this step."""
        raise NotImplementedError

    def required_predictions(self, num_segments: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(K,) bool masks of the segments that need the source and the target call."""
        raise NotImplementedError

    # ------------------------------------------------------------------------------ diffusers API
    @property
    def is_conditional(self) -> bool:
        """Always conditional: the mix needs the source, target and unconditional predictions."""
        return True

    @property
    def num_conditions(self) -> int:
        """Three predictions per step: source, target, unconditional."""
        return 3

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
    DESIGN.md section 2), with the first segment pinned to the source and the last to the target.

    Args:
        guidance_scale: CFG weight ``s`` (EDGE uses 2) or ``"edge_ramp"`` (EDGE's long-form ramp).
        lam: weight of the overlap cost.
        energy_weight: weight of the control energy.
        energy_weighting: ``c_t`` of the energy: ``"none"``, ``"ddim"`` (default; squared DDIM-mean
            coefficient of the control, keeps energy and overlap cost on one scale over the whole
            schedule where ``"none"`` follows the SNR over ~11 orders of magnitude) or ``"kl"``.
        solver: ``"exact"`` (box QP, no model call) or ``"adam"`` (the paper's 20 steps).
        trust_region: radius around the initial weights for ``"exact"``; ``None``: the whole box.
        init: ``"ramp"`` (linear 0..1), ``"constant"`` (0.5) or ``"uniform"`` (random).
        warm_start: start each step from the previous step's solution instead of ``init``.
        bounds: box of the weights.
        reference_schedule: ``w_ref`` of the prior (a schedule name).
        root_alignment: ``"cost"`` or ``"shift"`` (see :class:`MixingProblem`).
        pin_weight: ``None`` for hard pins, else the soft-pin weight.
        prior_weight: weight of ``sum_k (w_k - w_ref_k)^2``.
        adam_steps, adam_lr: the Adam solver's settings.
        start, stop: fractions of the steps between which weights are optimised (outside: ``init``).
        enabled: diffusers' switch; a disabled guider keeps the initial weights.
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
    ):
        super().__init__(guidance_scale, lam, energy_weight, energy_weighting, root_alignment, start, stop, enabled)
        _check_choice("solver", solver, SOLVERS)
        _check_choice("init", init, INITS)
        get_schedule(reference_schedule)
        _check_nonnegative(prior_weight=prior_weight)
        if pin_weight is not None:
            _check_nonnegative(pin_weight=pin_weight)
        if trust_region is not None and not float(trust_region) > 0:
            raise ValueError(f"`trust_region` must be None or > 0, got {trust_region}.")
        if not (len(bounds) == 2 and float(bounds[0]) < float(bounds[1])):
            raise ValueError(f"`bounds` must be (lower, upper) with lower < upper, got {bounds}.")
        if int(adam_steps) < 0 or not float(adam_lr) > 0:
            raise ValueError(f"`adam_steps` must be >= 0 and `adam_lr` > 0, got {adam_steps}, {adam_lr}.")

    def _problem_options(self) -> dict:
        return {"pins": DEFAULT_PINS, "pin_weight": self.config.pin_weight,
                "prior_weight": self.config.prior_weight, "w_ref": None}

    def build_problem(self, *args, **kwargs) -> MixingProblem:
        """As the base class, with the prior's reference weights from ``reference_schedule``."""
        problem = super().build_problem(*args, **kwargs)
        if self.config.prior_weight > 0:
            problem.w_ref = schedule_weights(self.config.reference_schedule, problem.num_segments,
                                             dtype=torch.float64)
        return problem

    def init_weights(self, batch_size: int, num_segments: int, generator=None, **like) -> torch.Tensor:
        """The configured ``init`` as (B, K), before pins are applied."""
        if self.config.init == "ramp":
            return torch.linspace(0.0, 1.0, num_segments, **like).expand(batch_size, num_segments).clone()
        if self.config.init == "constant":
            return torch.full((batch_size, num_segments), 0.5, **like)
        device = like.get("device")
        gen_device = generator.device if generator is not None else device
        u = torch.rand((batch_size, num_segments), generator=generator, device=gen_device,
                       dtype=like.get("dtype"))
        lo, hi = self.config.bounds
        return (lo + (hi - lo) * u).to(device)

    def choose_weights(self, problem, *, step, num_steps, previous=None, generator=None):
        """Solve the step's problem from the initial (or previous) weights."""
        like = dict(dtype=problem.p0.dtype, device=problem.p0.device)
        if self.config.warm_start and previous is not None:
            init = previous.to(**like)
        else:
            init = self.init_weights(problem.batch_size, problem.num_segments, generator, **like)
        if not (self.config.enabled and self.in_interval(step, num_steps)):
            return initial_weights(problem, init, tuple(self.config.bounds)), {"optimised": False}
        bounds = tuple(self.config.bounds)
        if self.config.solver == "exact":
            w, info = solve_exact(problem, bounds, self.config.trust_region, init, return_info=True)
        else:
            w, info = solve_adam(problem, bounds, self.config.adam_steps, self.config.adam_lr, init,
                                 return_info=True)
        return w, {"optimised": True, **info}

    def required_predictions(self, num_segments):
        """Hard pins at 0 need no target call, hard pins at 1 no source call."""
        need_source = torch.ones(num_segments, dtype=torch.bool)
        need_target = torch.ones(num_segments, dtype=torch.bool)
        if self.config.pin_weight is None:
            for k, value in _pins(num_segments).items():
                need_source[k] &= value != 1.0
                need_target[k] &= value != 0.0
        return need_source, need_target


class ScheduleGuidance(TransitionGuidance):
    """Heuristic baseline: ``w_k = f(k / (K - 1))`` at every step, recording the same E, C and J.

    Args:
        schedule: a name (``"linear"``, ``"sigmoid"``, ``"sine"``, ``"cosine"``) or a callable
            ``f(u: Tensor[K]) -> Tensor[K]`` (accepted at run time; such a guider cannot be saved).
        guidance_scale, lam, energy_weight, energy_weighting, root_alignment, start, stop, enabled:
            as in :class:`ControlEnergyGuidance` (they only affect what is recorded, and the mix).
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
    ):
        super().__init__(guidance_scale, lam, energy_weight, energy_weighting, root_alignment, start, stop, enabled)
        if isinstance(schedule, str) and schedule.startswith(CUSTOM_SCHEDULE_PREFIX):
            raise ValueError("a custom schedule cannot be restored from a config: pass the callable itself.")
        self._schedule: Callable = get_schedule(schedule)
        name = schedule_name(schedule)
        if name is None:
            name = CUSTOM_SCHEDULE_PREFIX + getattr(schedule, "__qualname__", type(schedule).__name__)
        self.register_to_config(schedule=name)

    def weights(self, num_segments: int, **like) -> torch.Tensor:
        """The schedule's fixed weights (K,)."""
        return schedule_weights(self._schedule, num_segments, **like)

    def choose_weights(self, problem, *, step, num_steps, previous=None, generator=None):
        """The fixed schedule, whatever the state."""
        w = self.weights(problem.num_segments, dtype=problem.p0.dtype, device=problem.p0.device)
        return w.expand(problem.batch_size, -1).clone(), {"optimised": False}

    def required_predictions(self, num_segments):
        """Segments at weight 0 need no target call, at weight 1 no source call."""
        w = self.weights(num_segments, dtype=torch.float64)
        return w != 1.0, w != 0.0


def _pins(num_segments: int) -> dict[int, float]:
    return {k % num_segments: v for k, v in DEFAULT_PINS.items()}


def _check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ValueError(f"`{name}` must be one of {choices}, got {value!r}.")


def _check_nonnegative(**values) -> None:
    for name, value in values.items():
        if not (math.isfinite(float(value)) and float(value) >= 0):
            raise ValueError(f"`{name}` must be a finite number >= 0, got {value}.")
