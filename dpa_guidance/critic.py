"""A critic inside the objective: its log density ratio on the x0 estimate, to first order in the weights.

The critic contract::

    critic_fn(x0, t) -> log_ratio
        x0: (N, L, *F) clean-sample estimates of N segments; t: (N,) timesteps in the scheduler's dtype;
        returns (N,) ``log r = log p_data(x0 | t) / p_model(x0 | t)``, differentiable in x0 (a discriminator's
        logit is one: ``log D / (1 - D)``).

M-DPA (Kim et al. 2023's discriminator guidance, read for the weights): the x0 estimate of segment k is affine
in its weight, ``x0_k(w) = x0_k(w0) + (w_k - w0_k) d_k`` with ``d_k = s (x0(B) - x0(A))_k``, so
``log r(x0(w)) ~ log r(x0(w0)) + sum_k <g_k, d_k> (w_k - w0_k)`` with ``g = grad log r`` at ``x0(w0)``. Maximising
the critic alongside minimising J adds the linear term ``-scale * <g_k, d_k> w_k`` to J: a box QP still, which
:func:`~dpa_guidance.solvers.solve_exact` solves exactly. A schedule has no weights to move; the same critic
shifts its x0 estimate along ``g`` instead (:func:`discriminator_guidance`).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from .energy import MixingProblem, _factor

CriticFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def critic_gradient(critic_fn: CriticFn, x0: torch.Tensor, timestep: torch.Tensor) -> torch.Tensor:
    """``grad_x0 sum log r(x0_n)`` for x0 (B, K, L, *F) scored per segment; shaped like x0."""
    B, K = x0.shape[:2]
    flat = x0.detach().reshape(B * K, *x0.shape[2:]).requires_grad_(True)
    t = torch.as_tensor(timestep, device=x0.device).reshape(-1)[:1].expand(B * K)
    with torch.enable_grad():
        log_ratio = critic_fn(flat, t)
        if tuple(log_ratio.shape) != (B * K,):
            raise ValueError(f"`critic_fn` must return one log density ratio per segment, ({B * K},), "
                             f"got {tuple(log_ratio.shape)}.")
        (grad,) = torch.autograd.grad(log_ratio.sum(), flat)
    if not torch.isfinite(grad).all():
        raise ValueError("the critic's gradient holds NaN or inf.")
    return grad.reshape(x0.shape)


def critic_linear_term(problem: MixingProblem, critic_fn: CriticFn, w: torch.Tensor, timestep: torch.Tensor,
                       scale: float) -> torch.Tensor:
    """The critic's first-order term in J around ``w`` (B, K): ``-scale * d log r(x0_k(w)) / d w_k``, float64.

    Pass it as :class:`MixingProblem`'s ``linear``; hard-pinned weights ignore it.
    """
    grad = critic_gradient(critic_fn, problem.x0(w.to(problem.p0.dtype)), timestep)
    dx0 = _factor(problem._x0_scale, problem.dp) * problem.dp  # d x0_k / d w_k
    slope = (grad.to(torch.float64) * dx0.to(torch.float64)).flatten(2).sum(-1)
    return (-float(scale) * slope).cpu()


def discriminator_guidance(x0: torch.Tensor, critic_fn: CriticFn, timestep: torch.Tensor, scale: float,
                           noise_variance: float) -> torch.Tensor:
    """The x0 estimate moved up the critic: ``x0 + scale * (1 - abar_t) * grad log r(x0)``, shaped like x0.

    Kim et al. (2023) add ``grad log r`` to the score. Through Tweedie's formula, with the network's Jacobian
    taken as ``1 / sqrt(abar_t)``, that moves x0 by ``(1 - abar_t) / abar_t * grad``; this takes ``(1 - abar_t)``
    (``noise_variance``) as the step: the same at low noise, bounded at high noise, where x0 says little.
    """
    return x0 + float(scale) * float(noise_variance) * critic_gradient(critic_fn, x0, timestep).to(x0.dtype)
