"""Mixing rules: ordinary CFG, or CFG++ (Chung et al. 2024, "CFG++: Manifold-constrained classifier free guidance").

Both rules mix the same prediction ``P_k(w)`` (and so share the objective J(w)); they differ in the update.
With ``abar'`` the next step's ``alpha_bar`` and ``sigma_t`` the step's noise std:

- ``"cfg"``: the scheduler steps with P alone, ``x_{t-1} = sqrt(abar') x0(P) + sqrt(1 - abar' - sigma_t^2) eps(P)
  + sigma_t z`` (DDIM; any supported scheduler).
- ``"cfg++"``: the x0 term comes from P, the re-noising direction from the unconditional prediction U,

      x_{t-1} = sqrt(abar') x0(P) + sqrt(1 - abar' - sigma_t^2) eps(U) + sigma_t z,

  with DDIM's ``sigma_t = eta sqrt((1 - abar') / (1 - abar) (1 - abar / abar'))``. DDPM's step is the
  posterior mean ``c0 x0 + ct x_t`` (``c0 = sqrt(abar') beta_t / (1 - abar)``, ``ct = sqrt(alpha_t) (1 - abar')
  / (1 - abar)``) plus ``sigma_t z``; CFG++ takes x0 = x0(P) and the state consistent with (x0(P), eps(U)),
  ``x~ = sqrt(abar) x0(P) + sqrt(1 - abar) eps(U)``, which is the formula above with ``sigma_t^2`` DDPM's
  posterior variance (DDIM at eta = 1; DDPM's ``variance_type`` sets the added noise only).

CFG++ runs through the scheduler's own ``step``: at the virtual state ``x~`` the native prediction whose x0 is
x0(P) has eps(U) as its eps, and DDIM's and DDPM's steps use the state only through that (x0, eps) pair and,
for DDPM, the posterior mean. So clipping and thresholding act on x0(P); with ``use_clipped_model_output``
DDIM re-derives the direction from the clipped x0 at ``x~``. CFG++'s lambda is ``guidance_scale`` (the paper
uses lambda in [0, 1]). Other schedulers are refused (:func:`check_mixing`).
"""

from __future__ import annotations

import torch
from diffusers import DDIMScheduler, DDPMScheduler

from .conversions import NoiseLevel, _bcast, from_x0, to_eps, to_x0

MIXINGS = ("cfg", "cfg++")
CFGPP_SCHEDULERS = (DDIMScheduler, DDPMScheduler)


def check_mixing(mixing: str, scheduler=None) -> str:
    """Return ``mixing`` (one of ``MIXINGS``); refuse ``"cfg++"`` with a scheduler not in ``CFGPP_SCHEDULERS``."""
    if mixing not in MIXINGS:
        raise ValueError(f"`mixing` must be one of {MIXINGS}, got {mixing!r}.")
    if mixing == "cfg++" and scheduler is not None and not isinstance(scheduler, CFGPP_SCHEDULERS):
        names = ", ".join(cls.__name__ for cls in CFGPP_SCHEDULERS)
        raise ValueError(f'`mixing="cfg++"` does not support {type(scheduler).__name__}; use one of {names}, '
                         'or `mixing="cfg"`.')
    return mixing


def cfgpp_step_inputs(prediction: torch.Tensor, uncond: torch.Tensor, x_t: torch.Tensor, prediction_type: str,
                      level: NoiseLevel) -> tuple[torch.Tensor, torch.Tensor]:
    """What ``scheduler.step`` takes for CFG++: ``(model_output, sample)`` at the virtual state ``x~``.

    Args:
        prediction: the stitched mixed native prediction P, (B, K, L, *F).
        uncond: the unconditional native prediction U, stitched like P.
        x_t: the state, (B, K, L, *F).
        prediction_type: the native prediction's type (``"epsilon"``, ``"sample"``, ``"v_prediction"``).
        level: the step's ``(alpha, sigma)`` = ``(sqrt(abar), sqrt(1 - abar))``, scalars or (B,).

    Returns:
        The native prediction with x0 = x0(P) at ``x~ = alpha x0(P) + sigma eps(U)``, and ``x~``.
    """
    x0 = to_x0(prediction, x_t, prediction_type, level)
    eps = to_eps(uncond, x_t, prediction_type, level)
    sample = _bcast(level.alpha, x0) * x0 + _bcast(level.sigma, eps) * eps
    return from_x0(x0, sample, prediction_type, level), sample
