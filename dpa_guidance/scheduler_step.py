"""A scheduler step that cannot make a NaN the model did not: ``guarded_step(scheduler, output, t, sample)``.

diffusers' DDIM step with ``eta > 0`` takes the square root of ``1 - alpha_bar_prev - sigma_t^2``. Exactly, that
term is ``(1 - alpha_bar_prev)^2 alpha_bar_t / (alpha_bar_prev (1 - alpha_bar_t)) >= 0`` at eta = 1 (and larger
below), but in float32 it can round below zero where ``alpha_bar_t`` is tiny: at 5 steps of a cosine schedule the
999 -> 799 step gives ``-5.96e-8``, whose square root is NaN, and every later step inherits it.
`guarded_step` computes that term with diffusers' own arithmetic first; only where it is negative does the step
take the term as 0 (the DDIM direction ``sqrt(term) * eps`` is then 0: ``x_prev = sqrt(alpha_bar_prev) x0 +
sigma_t noise``, x0 being diffusers' own estimate, clipped or thresholded as configured). Every other step is
diffusers' call as it is, bit for bit.

The other supported schedulers (DDPM, DPM-Solver multistep, flow-matching Euler) have no such term: DDPM clamps
its variance itself, DPM-Solver's ``sqrt(1 - exp(-2 h))`` has ``h >= 0`` on its increasing log-SNR grid, the
Euler step takes no root (``tests/test_scheduler_step.py`` runs 1 to 200 steps of each). For all of them a step
whose output holds NaN or inf from finite inputs raises :class:`NonFiniteStep`, naming the scheduler, the step,
its timestep and the term, so it is never blamed on the model.
"""

from __future__ import annotations

import torch
from diffusers import DDIMScheduler
from diffusers.utils.torch_utils import randn_tensor


class NonFiniteStep(ValueError):
    """A scheduler step returned NaN or inf from finite inputs (not the model's doing)."""


def ddim_direction_term(scheduler: DDIMScheduler, timestep, eta: float) -> tuple[torch.Tensor, torch.Tensor,
                                                                                torch.Tensor]:
    """``(1 - alpha_bar_prev - sigma_t^2, alpha_bar_prev, sigma_t)`` of a DDIM step, in diffusers' arithmetic."""
    prev = timestep - scheduler.config.num_train_timesteps // scheduler.num_inference_steps
    alpha_prev = scheduler.alphas_cumprod[prev] if prev >= 0 else scheduler.final_alpha_cumprod
    std = eta * scheduler._get_variance(timestep, prev) ** 0.5
    return 1 - alpha_prev - std**2, alpha_prev, std


def guarded_step(scheduler, model_output: torch.Tensor, timestep, sample: torch.Tensor, step: int | None = None,
                 check: bool = True, **kwargs):
    """``scheduler.step(model_output, timestep, sample, **kwargs)`` with DDIM's rounding guarded (module docstring).

    Args:
        scheduler: a diffusers scheduler (after ``set_timesteps``).
        model_output: the (guided) model output the scheduler steps with.
        timestep: the step's timestep.
        sample: the state x_t.
        step: the loop index, named in the error (optional).
        **kwargs: passed to ``scheduler.step`` (``eta``, ``variance_noise``, ``generator``...; not ``return_dict``).
        check (bool): refuse a non-finite ``prev_sample`` from finite inputs with :class:`NonFiniteStep` (this reads a
            value: a host sync on an accelerator; pass False there and check the state later).

    Returns:
        The scheduler's output object (``.prev_sample``, and ``.pred_original_sample`` where it has one).
    """
    if isinstance(scheduler, DDIMScheduler) and float(kwargs.get("eta", 0.0)) > 0:
        term, alpha_prev, std = ddim_direction_term(scheduler, timestep, float(kwargs["eta"]))
        if bool(term < 0):
            out = _ddim_step_without_direction(scheduler, model_output, timestep, sample, alpha_prev, std, kwargs)
            if check:
                _check_step(scheduler, model_output, timestep, sample, out.prev_sample, step)
            return out
    out = scheduler.step(model_output, timestep, sample, **kwargs)
    if check:
        _check_step(scheduler, model_output, timestep, sample, out.prev_sample, step)
    return out


def _ddim_step_without_direction(scheduler, model_output, timestep, sample, alpha_prev, std, kwargs):
    """The DDIM step with ``1 - alpha_bar_prev - sigma_t^2`` taken as 0: ``sqrt(alpha_bar_prev) x0 + sigma_t z``.

    diffusers' own step gives the x0 estimate (its direction term is NaN and discarded); the noise is the one it
    would have used: ``variance_noise``, or drawn from ``generator`` the way diffusers draws it.
    """
    kwargs = dict(kwargs)
    noise = kwargs.pop("variance_noise", None)
    generator = kwargs.pop("generator", None)
    if noise is None:
        noise = randn_tensor(model_output.shape, generator=generator, device=model_output.device,
                             dtype=model_output.dtype)
    out = scheduler.step(model_output, timestep, sample, variance_noise=noise, **kwargs)
    out.prev_sample = alpha_prev**0.5 * out.pred_original_sample + std * noise
    return out


def _check_step(scheduler, model_output, timestep, sample, prev_sample, step) -> None:
    """Raise :class:`NonFiniteStep` if the step made NaN or inf out of finite inputs."""
    if bool(torch.isfinite(prev_sample).all()) or not (bool(torch.isfinite(model_output).all())
                                                       and bool(torch.isfinite(sample).all())):
        return
    raise NonFiniteStep(non_finite_step_message(scheduler, timestep, step))


def non_finite_step_message(scheduler, timestep, step: int | None) -> str:
    """What a non-finite scheduler step says: the scheduler, the step, its timestep and the term."""
    where = f"step {step} (timestep {float(timestep):g})" if step is not None else f"timestep {float(timestep):g}"
    return (f"{type(scheduler).__name__}.step returned NaN or inf in `prev_sample` at {where} from a finite model "
            "output and state: the scheduler's arithmetic, not the model (try another number of steps or report "
            "the scheduler's configuration).")
