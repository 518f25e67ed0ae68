"""Affine maps between a model's native prediction and its eps / x0 estimates; scheduler noise levels.

Every supported forward process writes the noisy state as ``x_t = alpha * x0 + sigma * eps``:

- diffusion (DDPM/DDIM family): ``alpha = sqrt(alpha_bar)``, ``sigma = sqrt(1 - alpha_bar)``;
- flow matching (rectified flow): ``alpha = 1 - s``, ``sigma = s`` for the flow time ``s``.

Given ``x_t``, each native output (``"epsilon"``, ``"sample"`` = x0, ``"v_prediction"`` =
``alpha * eps - sigma * x0``, ``"flow"`` = ``eps - x0``) maps affinely to eps and to x0, so mixing
predictions is the same operation in every space. Coefficients are returned as ``(scale, offset)``
with ``estimate = scale * prediction + offset``.

:func:`scheduler_levels` reads one step's ``(alpha, sigma)`` from a scheduler the way its ``step``
uses them: the ``alphas_cumprod`` table for DDIM / DDPM, ``scheduler.sigmas`` for DPM-Solver and
flow matching (diffusers names the flow velocity ``"flow_prediction"``; this package ``"flow"``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from diffusers import DDIMScheduler, DDPMScheduler, DPMSolverMultistepScheduler, FlowMatchEulerDiscreteScheduler

PREDICTION_TYPES = ("epsilon", "sample", "v_prediction", "flow")
SUPPORTED_SCHEDULERS = (DDIMScheduler, DDPMScheduler, DPMSolverMultistepScheduler, FlowMatchEulerDiscreteScheduler)
_DIFFUSERS_PREDICTION_NAMES = {"flow_prediction": "flow"}


def check_prediction_type(prediction_type: str) -> str:
    """Return ``prediction_type`` or raise a ValueError listing the supported ones."""
    if prediction_type not in PREDICTION_TYPES:
        alias = _DIFFUSERS_PREDICTION_NAMES.get(prediction_type)
        hint = f" (diffusers' {prediction_type!r} is {alias!r} here)" if alias else ""
        raise ValueError(f"`prediction_type` must be one of {PREDICTION_TYPES}, got {prediction_type!r}{hint}.")
    return prediction_type


@dataclass(frozen=True)
class NoiseLevel:
    """Coefficients of ``x_t = alpha * x0 + sigma * eps`` at one step; tensors broadcast over the batch."""

    alpha: torch.Tensor
    sigma: torch.Tensor

    @classmethod
    def from_alpha_bar(cls, alpha_bar: torch.Tensor | float) -> NoiseLevel:
        """Diffusion: ``alpha = sqrt(alpha_bar)``, ``sigma = sqrt(1 - alpha_bar)``."""
        alpha_bar = torch.as_tensor(alpha_bar, dtype=torch.float64)
        if not torch.all((alpha_bar > 0) & (alpha_bar <= 1)):
            raise ValueError(f"`alpha_bar` must lie in (0, 1], got {alpha_bar.tolist()}.")
        return cls(alpha=alpha_bar.sqrt(), sigma=(1 - alpha_bar).clamp_min(0).sqrt())

    @classmethod
    def from_flow_sigma(cls, sigma: torch.Tensor | float) -> NoiseLevel:
        """Flow matching: ``x_t = (1 - sigma) x0 + sigma eps``."""
        sigma = torch.as_tensor(sigma, dtype=torch.float64)
        if not torch.all((sigma >= 0) & (sigma <= 1)):
            raise ValueError(f"flow `sigma` must lie in [0, 1], got {sigma.tolist()}.")
        return cls(alpha=1 - sigma, sigma=sigma)


def eps_coefficients(prediction_type: str, level: NoiseLevel, x_t: torch.Tensor):
    """``(scale, offset)`` with ``eps = scale * prediction + offset``; scale is (B,), offset like x_t."""
    a, s = level.alpha, level.sigma
    if prediction_type == "epsilon":
        return torch.ones_like(a), torch.zeros_like(x_t)
    if prediction_type == "sample":  # eps = (x - a x0) / s
        return -a / s, _bcast(1 / s, x_t) * x_t
    if prediction_type == "v_prediction":  # eps = a v + s x
        return a, _bcast(s, x_t) * x_t
    if prediction_type == "flow":  # eps = x + (1 - s) v
        return a, x_t
    raise ValueError(f"`prediction_type` must be one of {PREDICTION_TYPES}, got {prediction_type!r}.")


def x0_coefficients(prediction_type: str, level: NoiseLevel, x_t: torch.Tensor):
    """``(scale, offset)`` with ``x0 = scale * prediction + offset`` (Tweedie's estimate for eps models)."""
    a, s = level.alpha, level.sigma
    if prediction_type == "epsilon":  # x0 = (x - s eps) / a
        return -s / a, _bcast(1 / a, x_t) * x_t
    if prediction_type == "sample":
        return torch.ones_like(a), torch.zeros_like(x_t)
    if prediction_type == "v_prediction":  # x0 = a x - s v
        return -s, _bcast(a, x_t) * x_t
    if prediction_type == "flow":  # x0 = x - s v
        return -s, x_t
    raise ValueError(f"`prediction_type` must be one of {PREDICTION_TYPES}, got {prediction_type!r}.")


def eps_scale(prediction_type: str, level: NoiseLevel) -> torch.Tensor:
    """The ``scale`` of :func:`eps_coefficients` alone, without building its offset (a tensor like the state)."""
    a, s = level.alpha, level.sigma
    check_prediction_type(prediction_type)
    if prediction_type == "epsilon":
        return torch.ones_like(a)
    return -a / s if prediction_type == "sample" else a


def x0_state_coefficients(prediction_type: str, level: NoiseLevel) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``(scale, state)`` with ``x0 = scale * prediction + state * x_t``; ``state`` None: no offset.

    :func:`x0_coefficients`'s offset is ``state * x_t``; this form lets x0 be formed on part of the frames only.
    """
    a, s = level.alpha, level.sigma
    check_prediction_type(prediction_type)
    if prediction_type == "epsilon":
        return -s / a, 1 / a
    if prediction_type == "sample":
        return torch.ones_like(a), None
    if prediction_type == "v_prediction":
        return -s, a
    return -s, torch.ones_like(s)  # flow


def to_eps(prediction: torch.Tensor, x_t: torch.Tensor, prediction_type: str, level: NoiseLevel):
    """Convert a native prediction to the eps estimate."""
    scale, offset = eps_coefficients(prediction_type, level, x_t)
    return _bcast(scale, prediction) * prediction + offset


def to_x0(prediction: torch.Tensor, x_t: torch.Tensor, prediction_type: str, level: NoiseLevel):
    """Convert a native prediction to the x0 estimate."""
    scale, offset = x0_coefficients(prediction_type, level, x_t)
    return _bcast(scale, prediction) * prediction + offset


def from_x0(x0: torch.Tensor, x_t: torch.Tensor, prediction_type: str, level: NoiseLevel):
    """The native prediction whose x0 estimate is ``x0`` at state ``x_t`` (inverse of :func:`to_x0`)."""
    scale, offset = x0_coefficients(prediction_type, level, x_t)
    return (x0 - offset) / _bcast(scale, x0)


def _bcast(coef: torch.Tensor, like: torch.Tensor) -> torch.Tensor | float:
    """Reshape a scalar or (B,) coefficient to broadcast against ``like`` (B, ...), in its dtype.

    A host coefficient holding one value (0-dim, or (B,) all equal: one timestep for the batch) comes back as a
    Python float of that dtype's value: the same product, and no copy to an accelerator (which would wait for its
    queued work).
    """
    coef = torch.as_tensor(coef)
    if coef.device.type == "cpu" and coef.dim() <= 1 and coef.numel() > 0:
        flat = coef.reshape(-1)
        if flat.numel() == 1 or bool((flat == flat[0]).all()):
            return float(flat[0].to(like.dtype))
    coef = coef.to(like.device).to(like.dtype)
    if coef.dim() == 0:
        return coef
    return coef.reshape(coef.shape + (1,) * (like.dim() - coef.dim()))


# --------------------------------------------------------------------------------- scheduler glue
@dataclass(frozen=True)
class StepLevels:
    """One scheduler step: noise levels now and after it, its noise std, and MixingProblem's level.

    ``alpha_bar`` is set for diffusion schedulers, ``sigma`` for flow matching (the other is None).
    """

    level: NoiseLevel
    level_next: NoiseLevel
    noise_std: torch.Tensor
    alpha_bar: torch.Tensor | None
    sigma: torch.Tensor | None


def check_scheduler(scheduler) -> None:
    """Refuse a scheduler that is not one of ``SUPPORTED_SCHEDULERS``, naming it and the supported ones."""
    if not isinstance(scheduler, SUPPORTED_SCHEDULERS):
        names = ", ".join(cls.__name__ for cls in SUPPORTED_SCHEDULERS)
        raise TypeError(f"`scheduler` {type(scheduler).__name__} is not supported; use one of {names}.")
    if isinstance(scheduler, DPMSolverMultistepScheduler):
        flow_output = scheduler.config.prediction_type == "flow_prediction"
        if flow_output != bool(scheduler.config.use_flow_sigmas):
            raise ValueError("DPMSolverMultistepScheduler needs `use_flow_sigmas=True` exactly when "
                             f"`prediction_type='flow_prediction'`, got use_flow_sigmas="
                             f"{scheduler.config.use_flow_sigmas} with {scheduler.config.prediction_type!r}.")


def is_flow_scheduler(scheduler) -> bool:
    """Whether the scheduler runs the flow-matching process ``x_t = (1 - sigma) x0 + sigma eps``."""
    check_scheduler(scheduler)
    if isinstance(scheduler, FlowMatchEulerDiscreteScheduler):
        return True
    return isinstance(scheduler, DPMSolverMultistepScheduler) and bool(scheduler.config.use_flow_sigmas)


def scheduler_prediction_type(scheduler) -> str:
    """The native prediction the scheduler expects, in ``PREDICTION_TYPES`` names."""
    check_scheduler(scheduler)
    if isinstance(scheduler, FlowMatchEulerDiscreteScheduler):
        return "flow"
    declared = scheduler.config.prediction_type
    return _DIFFUSERS_PREDICTION_NAMES.get(declared, declared)


def resolve_prediction_type(scheduler, prediction_type: str | None = None) -> str:
    """The model's prediction type (default: the scheduler's), refused where it disagrees with the scheduler."""
    expected = check_prediction_type(scheduler_prediction_type(scheduler))
    if prediction_type is None:
        return expected
    check_prediction_type(prediction_type)
    if prediction_type != expected:
        raise ValueError(f"`prediction_type={prediction_type!r}` disagrees with {type(scheduler).__name__}, "
                         f"which expects {expected!r}; {_prediction_type_advice(scheduler, prediction_type)}.")
    return prediction_type


def _prediction_type_advice(scheduler, prediction_type: str) -> str:
    """How to get a supported scheduler that steps a ``prediction_type`` model (diffusers' names in the advice)."""
    name = type(scheduler).__name__
    if prediction_type == "flow":
        dpm = (f"{name}.from_config(scheduler.config, prediction_type='flow_prediction', use_flow_sigmas=True)"
               if isinstance(scheduler, DPMSolverMultistepScheduler)
               else "DPMSolverMultistepScheduler(prediction_type='flow_prediction', use_flow_sigmas=True)")
        return f"a flow-velocity model needs a flow-matching scheduler: FlowMatchEulerDiscreteScheduler() or {dpm}"
    if isinstance(scheduler, FlowMatchEulerDiscreteScheduler):
        return (f"{name} steps flow-velocity models only ('flow', v = eps - x0) and has no prediction type to "
                f"configure; for a model predicting {prediction_type!r} use DDIMScheduler, DDPMScheduler or "
                f"DPMSolverMultistepScheduler with prediction_type={prediction_type!r}")
    flow_off = ", use_flow_sigmas=False" if isinstance(scheduler, DPMSolverMultistepScheduler) else ""
    return (f"configure the scheduler with the model's prediction type: "
            f"{name}.from_config(scheduler.config, prediction_type={prediction_type!r}{flow_off})")


def is_stochastic(scheduler, eta: float = 0.0) -> bool:
    """Whether the scheduler's ``step`` draws fresh noise (DDIM: ``eta > 0``; DDPM: always)."""
    check_scheduler(scheduler)
    if isinstance(scheduler, DDIMScheduler):
        return eta > 0
    if isinstance(scheduler, DDPMScheduler):
        return True
    if isinstance(scheduler, DPMSolverMultistepScheduler):
        return scheduler.config.algorithm_type.startswith("sde")
    return bool(scheduler.config.stochastic_sampling)


def ancestral_std(level: NoiseLevel, level_next: NoiseLevel) -> torch.Tensor:
    """Noise std of an ancestral step (DDPM, DDIM eta 1, SDE-DPM-Solver): ``sigma' sqrt(1 - e^(-2h))``.

    ``h = lambda' - lambda`` with ``lambda = log(alpha / sigma)``; for diffusion this is DDPM's posterior
    std ``sqrt((1 - abar') / (1 - abar) * (1 - abar / abar'))``.
    """
    decay = level.alpha * level_next.sigma / (level.sigma * level_next.alpha)  # e^(-h)
    return level_next.sigma * (1 - decay**2).clamp_min(0).sqrt()


def scheduler_levels(scheduler, step: int, eta: float = 0.0) -> StepLevels:
    """The noise levels of step ``step`` (an index into ``scheduler.timesteps``) as its ``step`` uses them.

    Args:
        scheduler: one of ``SUPPORTED_SCHEDULERS``, after ``set_timesteps``.
        step: the loop index i of the step.
        eta: DDIM's noise scale (other schedulers ignore it).
    """
    check_scheduler(scheduler)
    if getattr(scheduler, "num_inference_steps", None) is None:
        raise ValueError(f"call `{type(scheduler).__name__}.set_timesteps(...)` before sampling.")
    num_steps = len(scheduler.timesteps)
    if not 0 <= int(step) < num_steps:
        raise ValueError(f"`step` must satisfy 0 <= step < {num_steps} (the scheduler's steps), got {step}.")
    if isinstance(scheduler, (DDIMScheduler, DDPMScheduler)):
        level, level_next, abar, sigma = _table_levels(scheduler, int(step))
    else:
        level, level_next, abar, sigma = _sigma_levels(scheduler, int(step))
    if isinstance(scheduler, FlowMatchEulerDiscreteScheduler):
        std = level_next.sigma if scheduler.config.stochastic_sampling else torch.zeros_like(level.sigma)
    else:
        factor = float(eta) if isinstance(scheduler, DDIMScheduler) else float(is_stochastic(scheduler))
        std = factor * ancestral_std(level, level_next)
    return StepLevels(level, level_next, std, abar, sigma)


def _table_levels(scheduler, step: int):
    """DDIM steps to ``t - T // n`` (``final_alpha_cumprod`` below 0), DDPM to the next timestep (1 below 0)."""
    table = scheduler.alphas_cumprod.detach().cpu().to(torch.float64)
    timesteps = scheduler.timesteps
    t = int(timesteps[step])
    if isinstance(scheduler, DDIMScheduler):
        prev = t - scheduler.config.num_train_timesteps // scheduler.num_inference_steps
        final = scheduler.final_alpha_cumprod
    else:
        prev = int(timesteps[step + 1]) if step + 1 < len(timesteps) else -1
        final = 1.0
    abar = table[t]
    abar_next = table[prev] if prev >= 0 else torch.as_tensor(final).detach().cpu().to(torch.float64)
    return NoiseLevel.from_alpha_bar(abar), NoiseLevel.from_alpha_bar(abar_next), abar, None


def _sigma_levels(scheduler, step: int):
    """DPM-Solver's ``sigma = sigma_t / alpha_t`` (or flow sigmas) and flow matching's sigmas."""
    sigmas = scheduler.sigmas.detach().cpu().to(torch.float64)
    sigma, sigma_next = sigmas[step], sigmas[step + 1]
    if is_flow_scheduler(scheduler):
        return NoiseLevel.from_flow_sigma(sigma), NoiseLevel.from_flow_sigma(sigma_next), None, sigma
    abar, abar_next = 1 / (1 + sigma**2), 1 / (1 + sigma_next**2)
    return NoiseLevel.from_alpha_bar(abar), NoiseLevel.from_alpha_bar(abar_next), abar, None
