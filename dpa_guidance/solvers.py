"""Solvers for the per-step mixing weights: the exact box QP and the paper's 20 Adam steps.

Both keep hard pins fixed and stay in ``bounds``. ``solve_exact`` minimises J over the box intersected
with the trust region ``|w - w_init| <= r`` (DESIGN.md section 2): J is a convex quadratic
(:meth:`dpa_guidance.energy.MixingProblem.quadratic`), so this is a small K x K bounded QP, solved
batched by projected Newton iterations (Bertsekas 1982, "Projected Newton methods for optimization
problems with simple constraints") until the KKT conditions hold. No model call, no autograd.
"""

from __future__ import annotations

import math
import warnings

import torch

from .energy import MixingProblem, ramp_weights

ARMIJO_FRACTION = 1e-4
KKT_TOLERANCE = 1e-10  # in units of w: |gradient_i| / Q_ii on free coordinates
_RIDGE = 1e-12  # relative proximal ridge for a singular Q (moves the optimum by ~1e-12)
_LINE_SEARCH = 0.5 ** torch.arange(0, 48, dtype=torch.float64)


def box_qp(
    Q: torch.Tensor, q: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor, x0: torch.Tensor,
    max_iter: int | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Minimise ``x^T Q x + 2 q^T x`` over ``lower <= x <= upper``, batched and in float64.

    Args:
        Q: (B, n, n) symmetric positive semi-definite.
        q: (B, n).
        lower: (B, n) lower bounds; ``lower == upper`` fixes a coordinate.
        upper: (B, n) upper bounds.
        x0: (B, n) starting point (projected onto the box).
        max_iter: iteration cap, default ``4 n + 20``.

    Returns:
        The minimiser (B, n) and ``{"iterations": (B,), "kkt_residual": (B,)}``.
    """
    B, n = q.shape
    fixed = lower >= upper
    x = torch.minimum(torch.maximum(x0, lower), upper)
    # A proximal ridge toward the start makes Q positive definite; flat directions stay where they start.
    diag = Q.diagonal(dim1=-2, dim2=-1)
    ridge = _RIDGE * diag.abs().amax(-1).clamp_min(torch.finfo(Q.dtype).tiny)
    Q = Q + torch.diag_embed(ridge[:, None].expand(B, n))
    q = q - ridge[:, None] * x
    diag = Q.diagonal(dim1=-2, dim2=-1)
    iterations = torch.zeros(B, dtype=torch.long, device=Q.device)
    for _ in range(max_iter or 4 * n + 20):
        g = torch.baddbmm(q.unsqueeze(-1), Q, x.unsqueeze(-1)).squeeze(-1)  # half the gradient
        residual = _kkt_residual(x, g, diag, lower, upper, fixed)
        active = residual > KKT_TOLERANCE
        if not active.any():
            break
        iterations += active
        direction = _projected_newton_direction(Q, g, diag, x, lower, upper, fixed, residual)
        x = torch.where(active[:, None], _arc_search(Q, g, x, direction, lower, upper), x)
    else:
        g = torch.baddbmm(q.unsqueeze(-1), Q, x.unsqueeze(-1)).squeeze(-1)
        residual = _kkt_residual(x, g, diag, lower, upper, fixed)
        if (residual > 1e3 * KKT_TOLERANCE).any():
            warnings.warn(f"box_qp stopped before the KKT conditions held (residual {residual.max():.2e}).",
                          RuntimeWarning, stacklevel=2)
    return x, {"iterations": iterations, "kkt_residual": residual}


def _kkt_residual(x, g, diag, lower, upper, fixed) -> torch.Tensor:
    """Largest KKT violation per batch element, as a Newton step length ``|g_i| / Q_ii``."""
    violation = torch.where(x <= lower, (-g).clamp_min(0), torch.where(x >= upper, g.clamp_min(0), g.abs()))
    return torch.where(fixed, 0.0, violation / diag).amax(-1)


def _projected_newton_direction(Q, g, diag, x, lower, upper, fixed, residual) -> torch.Tensor:
    """Newton step on the free coordinates, scaled gradient step on the binding ones (eps-binding set)."""
    eps = residual.clamp_max(1e-3)[:, None] * (upper - lower)
    binding = fixed | ((x <= lower + eps) & (g > 0)) | ((x >= upper - eps) & (g < 0))
    free = ~binding
    both_free = free[:, :, None] & free[:, None, :]
    system = torch.where(both_free, Q, 0.0) + torch.diag_embed(torch.where(binding, diag, 0.0))
    chol, _ = torch.linalg.cholesky_ex(system)  # SPD: a principal block of Q plus a positive diagonal
    rhs = torch.where(fixed, 0.0, -g).unsqueeze(-1)
    return torch.cholesky_solve(rhs, chol).squeeze(-1)


def _arc_search(Q, g, x, direction, lower, upper) -> torch.Tensor:
    """Armijo backtracking along the projection arc ``clip(x + alpha d)``: the full step first, then halvings."""
    def armijo(alpha):
        trial = torch.minimum(torch.maximum(x.unsqueeze(-2) + alpha * direction.unsqueeze(-2), lower.unsqueeze(-2)),
                              upper.unsqueeze(-2))  # (B, S, n)
        delta = trial - x.unsqueeze(-2)
        linear = -2 * (delta * g.unsqueeze(-2)).sum(-1)  # predicted decrease
        decrease = linear - (torch.matmul(delta, Q) * delta).sum(-1)  # exact decrease of a quadratic
        return trial, (decrease >= ARMIJO_FRACTION * linear) & (linear > 0)

    trial, accept = armijo(torch.ones(1, 1, dtype=x.dtype, device=x.device))
    if accept.all():
        return trial[:, 0]
    trials, accepts = armijo(_LINE_SEARCH.to(x.device)[:, None])
    first = accepts.int().argmax(-1)
    chosen = trials[torch.arange(x.shape[0], device=x.device), first]
    return torch.where(accepts.any(-1)[:, None], chosen, x)


def initial_weights(problem: MixingProblem, init: torch.Tensor | None = None, bounds=(0.0, 1.0)) -> torch.Tensor:
    """The start point (B, K): ``init`` ((K,) or (B, K)) or the linear ramp, pins set, clipped to bounds."""
    B, K = problem.batch_size, problem.num_segments
    like = dict(dtype=problem.p0.dtype, device=problem.p0.device)
    if init is None:
        w = ramp_weights(K, B, **like)
    else:
        w = torch.as_tensor(init, **like)
        if w.shape not in ((K,), (B, K)):
            raise ValueError(f"`init` must be (K,) or (B, K) = ({K},) or {(B, K)}, got {tuple(w.shape)}.")
        if not torch.isfinite(w).all():
            raise ValueError("`init` contains NaN or inf.")
        w = w.expand(B, K).clone()
    w = w.clamp(*bounds)
    for k, value in problem.pins.items():
        w[:, k] = value
    return w


def _check_bounds(bounds) -> tuple[float, float]:
    lo, hi = (float(b) for b in bounds)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"`bounds` must be finite with lower < upper, got {tuple(bounds)}.")
    return lo, hi


def solve_exact(
    problem: MixingProblem,
    bounds: tuple[float, float] = (0.0, 1.0),
    trust_region: float | None = 0.2,
    init: torch.Tensor | None = None,
    return_info: bool = False,
):
    """The exact minimiser of J over the box intersected with the trust region around ``init``.

    Args:
        problem: the step's :class:`MixingProblem`.
        bounds: box for the weights, default [0, 1].
        trust_region: radius ``r`` of ``|w - w_init| <= r`` (default 0.2, about the reach of 20 Adam
            steps of lr 0.01); ``None`` gives the global minimiser over the box.
        init: start and trust-region centre, (K,) or (B, K); default the linear ramp.
        return_info: also return solver diagnostics.

    Returns:
        w (B, K) in the problem's dtype (and a dict of diagnostics if ``return_info``). Hard-pinned
        weights keep their pin values; soft-pinned ones are bounded by ``bounds`` only.
    """
    lo, hi = _check_bounds(bounds)
    if trust_region is not None and not (math.isfinite(float(trust_region)) and float(trust_region) > 0):
        raise ValueError(f"`trust_region` must be None or a finite number > 0, got {trust_region}.")
    w0 = initial_weights(problem, init, (lo, hi)).to(torch.float64)
    lower, upper = torch.full_like(w0, lo), torch.full_like(w0, hi)
    if trust_region is not None:
        tr = torch.ones_like(w0, dtype=torch.bool)
        tr[:, list(problem.pins)] = False
        lower = torch.where(tr, torch.maximum(lower, w0 - trust_region), lower)
        upper = torch.where(tr, torch.minimum(upper, w0 + trust_region), upper)
    hard = ~problem.free_mask().to(w0.device)
    lower = torch.where(hard, w0, lower)
    upper = torch.where(hard, w0, upper)
    Q, q, _ = problem.quadratic()
    w, info = box_qp(Q, q, lower, upper, w0)
    if trust_region is not None:
        free = ~hard
        at_edge = ((w <= lower) & (lower > lo)) | ((w >= upper) & (upper < hi))
        info["trust_region_active"] = (at_edge & free).sum(-1)
    w = w.to(problem.p0.dtype)
    return (w, info) if return_info else w


def solve_adam(
    problem: MixingProblem,
    bounds: tuple[float, float] = (0.0, 1.0),
    steps: int = 20,
    lr: float = 0.01,
    init: torch.Tensor | None = None,
    return_info: bool = False,
):
    """The paper's solver: ``steps`` Adam steps on J by autograd from ``init``, clipped to bounds each step.

    Returns w (B, K) (and ``{"steps": steps}`` if ``return_info``); hard pins are held.
    """
    lo, hi = _check_bounds(bounds)
    if int(steps) < 0 or not (math.isfinite(float(lr)) and float(lr) > 0):
        raise ValueError(f"`steps` must be >= 0 and `lr` > 0, got steps={steps}, lr={lr}.")
    w0 = initial_weights(problem, init, (lo, hi))
    hard = ~problem.free_mask().to(w0.device)
    w = w0.clone().requires_grad_(True)
    optimizer = torch.optim.Adam([w], lr=lr)
    with torch.enable_grad():
        for _ in range(int(steps)):
            optimizer.zero_grad()
            problem.objective(w).sum().backward()  # elements are independent: the sum separates
            w.grad[:, hard] = 0
            optimizer.step()
            with torch.no_grad():
                w.clamp_(lo, hi)
                w[:, hard] = w0[:, hard]
    w = w.detach()
    return (w, {"steps": int(steps)}) if return_info else w
