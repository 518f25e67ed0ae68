"""Solvers for the per-step mixing weights: the exact box QP and the paper's 20 Adam steps.

Both keep hard pins fixed and stay in ``bounds``. ``solve_exact`` minimises J over the box intersected
with the trust region ``|w - w_init| <= r`` (docs/method.md): J is a convex quadratic
(:meth:`dpa_guidance.energy.MixingProblem.quadratic`), so this is a small K x K bounded QP, solved
batched by projected Newton iterations (Bertsekas 1982, "Projected Newton methods for optimization
problems with simple constraints") until the KKT conditions hold; Q is tridiagonal, so each Newton
system is solved in O(B K). No model call, no autograd.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import torch
from scipy.linalg import lapack

from .energy import MixingProblem, _to_device, ramp_weights

ARMIJO_FRACTION = 1e-4
KKT_TOLERANCE = 1e-10  # in units of w: |gradient_i| / Q_ii on free coordinates
_RIDGE = 1e-12  # relative proximal ridge for a singular Q (moves the optimum by ~1e-12)
_LINE_SEARCH = 0.5 ** np.arange(0, 48)


class NonFiniteSystem(ValueError):
    """The mixing problem's system holds NaN or inf: non-finite predictions reached the solver."""


def box_qp(
    Q: torch.Tensor, q: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor, x0: torch.Tensor,
    max_iter: int | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Minimise ``x^T Q x + 2 q^T x`` over ``lower <= x <= upper`` for tridiagonal Q, batched, in float64.

    The mixing problem's Q couples only consecutive segments, so every Newton system is tridiagonal: the
    whole batch is one block-diagonal tridiagonal solve (LAPACK ``gtsv``). The iterations run in NumPy,
    whose per-call overhead on arrays this small is a fraction of torch's.

    Args:
        Q: (B, n, n) symmetric positive semi-definite and tridiagonal.
        q: (B, n).
        lower: (B, n) lower bounds; ``lower == upper`` fixes a coordinate.
        upper: (B, n) upper bounds.
        x0: (B, n) starting point (projected onto the box).
        max_iter: iteration cap, default ``4 n + 20``.

    Returns:
        The minimiser (B, n) and ``{"iterations": (B,), "kkt_residual": (B,)}``, on ``q``'s device.
    """
    if Q.dim() != 3 or Q.shape[1] != Q.shape[2] or Q.shape[:2] != q.shape:
        raise ValueError(f"`Q` must be (B, n, n) and `q` (B, n), got {tuple(Q.shape)} and {tuple(q.shape)}.")
    Qn, qn, lo, hi, start = (t.detach().cpu().to(torch.float64).numpy() for t in (Q, q, lower, upper, x0))
    diag, off = np.diagonal(Qn, 0, 1, 2), np.diagonal(Qn, 1, 1, 2)
    if np.triu(Qn, 2).any() or np.tril(Qn, -2).any() or not np.array_equal(off, np.diagonal(Qn, -1, 1, 2)):
        raise ValueError("`Q` must be symmetric tridiagonal (the mixing problem couples consecutive segments only).")
    x, iterations, residual = _box_qp_tridiagonal(diag, off, qn, lo, hi, start, max_iter=max_iter)
    like = dict(dtype=torch.float64, device=q.device)
    info = {"iterations": torch.as_tensor(iterations, device=q.device),
            "kkt_residual": torch.as_tensor(residual, **like)}
    return torch.as_tensor(x, **like), info


def _box_qp_tridiagonal(diag, off, q, lower, upper, x0, max_iter=None):
    """Projected Newton (Bertsekas 1982) on NumPy arrays: diag (B, n), off (B, n-1), the rest (B, n)."""
    B, n = q.shape
    if not (np.isfinite(diag).all() and np.isfinite(off).all() and np.isfinite(q).all()):
        raise NonFiniteSystem("the box QP's system holds NaN or inf (are the model's predictions finite?).")
    fixed = lower >= upper
    x = np.minimum(np.maximum(x0, lower), upper)
    # A proximal ridge toward the start makes Q positive definite; flat directions stay where they start.
    ridge = _RIDGE * np.maximum(np.abs(diag).max(-1), np.finfo(np.float64).tiny)
    diag = diag + ridge[:, None]
    q = q - ridge[:, None] * x
    iterations = np.zeros(B, dtype=np.int64)
    for _ in range(max_iter or 4 * n + 20):
        g = _tridiagonal_matvec(diag, off, x) + q  # half the gradient
        residual = _kkt_residual(x, g, diag, lower, upper, fixed)
        active = residual > KKT_TOLERANCE
        if not active.any():
            return x, iterations, residual
        iterations += active
        # eps-binding set: near a bound with the gradient pushing out; Newton step on the rest
        eps = np.minimum(residual, 1e-3)[:, None] * (upper - lower)
        binding = fixed | ((x <= lower + eps) & (g > 0)) | ((x >= upper - eps) & (g < 0))
        coupling = np.where(binding[:, :-1] | binding[:, 1:], 0.0, off)
        direction = _tridiagonal_solve(diag, coupling, np.where(fixed, 0.0, -g))
        x = np.where(active[:, None], _arc_search(diag, off, g, x, direction, lower, upper), x)
    g = _tridiagonal_matvec(diag, off, x) + q
    residual = _kkt_residual(x, g, diag, lower, upper, fixed)
    if (residual > 1e3 * KKT_TOLERANCE).any():
        warnings.warn(f"box_qp stopped before the KKT conditions held (residual {residual.max():.2e}).",
                      RuntimeWarning, stacklevel=3)
    return x, iterations, residual


def _tridiagonal_matvec(diag, off, x):
    """``Q x`` for symmetric tridiagonal Q given by its diagonal and first off-diagonal."""
    y = diag * x
    y[:, :-1] += off * x[:, 1:]
    y[:, 1:] += off * x[:, :-1]
    return y


def _tridiagonal_quadratic(diag, off, v):
    """``v^T Q v`` over the last axis of v (..., n); diag and off broadcast against it."""
    return (diag * v * v).sum(-1) + 2 * (off * v[..., :-1] * v[..., 1:]).sum(-1)


def _tridiagonal_solve(diag, off, rhs):
    """Solve the B tridiagonal systems at once as one block-diagonal system of size B n (LAPACK gtsv)."""
    B, n = rhs.shape
    coupling = np.zeros((B, n))
    coupling[:, :-1] = off  # zero between blocks: the systems stay independent
    coupling = coupling.ravel()[:-1]
    *_, x, info = lapack.dgtsv(coupling, diag.ravel(), coupling, rhs.ravel())
    if info != 0:
        raise FloatingPointError(f"the Newton system of the box QP is singular (LAPACK gtsv info {info}).")
    return x.reshape(B, n)


def _kkt_residual(x, g, diag, lower, upper, fixed):
    """Largest KKT violation per batch element, as a Newton step length ``|g_i| / Q_ii``."""
    violation = np.where(x <= lower, np.maximum(-g, 0), np.where(x >= upper, np.maximum(g, 0), np.abs(g)))
    return np.where(fixed, 0.0, violation / diag).max(-1)


def _arc_search(diag, off, g, x, direction, lower, upper):
    """Armijo backtracking along the projection arc ``clip(x + alpha d)``: the full step first, then halvings."""

    def armijo(alpha):
        trial = np.minimum(np.maximum(x[:, None] + alpha[None, :, None] * direction[:, None], lower[:, None]),
                           upper[:, None])  # (B, S, n)
        delta = trial - x[:, None]
        linear = -2 * (delta * g[:, None]).sum(-1)  # predicted decrease
        decrease = linear - _tridiagonal_quadratic(diag[:, None], off[:, None], delta)  # exact for a quadratic
        return trial, (decrease >= ARMIJO_FRACTION * linear) & (linear > 0)

    trial, accept = armijo(np.ones(1))
    if accept.all():
        return trial[:, 0]
    trials, accepts = armijo(_LINE_SEARCH)
    chosen = trials[np.arange(x.shape[0]), accepts.argmax(-1)]
    return np.where(accepts.any(-1)[:, None], chosen, x)


def initial_weights(problem: MixingProblem, init: torch.Tensor | None = None, bounds=(0.0, 1.0)) -> torch.Tensor:
    """The start point (B, K): ``init`` ((K,) or (B, K)) or the linear ramp, pins set, clipped to bounds."""
    return _to_device(_start_point(problem, init, bounds), problem.p0.device)


def _start_point(problem: MixingProblem, init: torch.Tensor | None, bounds) -> torch.Tensor:
    """:func:`initial_weights` on the host, in the problem's dtype (the solvers work there)."""
    B, K = problem.batch_size, problem.num_segments
    like = dict(dtype=problem.p0.dtype, device="cpu")
    if init is None:
        w = ramp_weights(K, B, **like)
    else:
        w = torch.as_tensor(init).to(**like)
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
        return_info: also return solver diagnostics (host tensors).

    Returns:
        w (B, K) in the problem's dtype on its device (and a dict of diagnostics if ``return_info``).
        Hard-pinned weights keep their pin values; soft-pinned ones are bounded by ``bounds`` only.

    The QP is solved on the host: the system's inner products come over in one copy (on an accelerator the
    step's one host sync, `MixingProblem._host_system`) and w goes back without blocking.
    """
    lo, hi = _check_bounds(bounds)
    if trust_region is not None and not (math.isfinite(float(trust_region)) and float(trust_region) > 0):
        raise ValueError(f"`trust_region` must be None or a finite number > 0, got {trust_region}.")
    w0 = _start_point(problem, init, (lo, hi)).to(torch.float64).numpy()
    lower, upper = np.full_like(w0, lo), np.full_like(w0, hi)
    if trust_region is not None:
        tr = np.ones(w0.shape[1], dtype=bool)
        tr[list(problem.pins)] = False
        lower = np.where(tr, np.maximum(lower, w0 - trust_region), lower)
        upper = np.where(tr, np.minimum(upper, w0 + trust_region), upper)
    hard = (~problem.free_mask()).numpy()
    lower = np.where(hard, w0, lower)
    upper = np.where(hard, w0, upper)
    diag, off, q, _ = problem._host_system
    w, iterations, residual = _box_qp_tridiagonal(diag, off, q, lower, upper, w0)
    info = {"iterations": torch.as_tensor(iterations), "kkt_residual": torch.as_tensor(residual)}
    if trust_region is not None:
        at_edge = ((w <= lower) & (lower > lo)) | ((w >= upper) & (upper < hi))
        info["trust_region_active"] = torch.as_tensor((at_edge & ~hard).sum(-1))
    w = _to_device(torch.from_numpy(w).to(problem.p0.dtype), problem.p0.device)
    return (w, info) if return_info else w


ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8


def solve_adam(
    problem: MixingProblem,
    bounds: tuple[float, float] = (0.0, 1.0),
    steps: int = 20,
    lr: float = 0.01,
    init: torch.Tensor | None = None,
    return_info: bool = False,
):
    """The paper's solver: ``steps`` Adam steps on J from ``init``, clipped to bounds each step.

    Adam (Kingma & Ba 2015) with ``torch.optim.Adam``'s defaults (betas 0.9, 0.999, eps 1e-8, bias-corrected),
    on the gradient ``2 (Q w + q)`` of J's quadratic form (:meth:`MixingProblem.quadratic`), which is J's
    gradient (autograd on the predictions would give it to rounding), in float64 on the host: no pass over
    the predictions per Adam step. Returns w (B, K) in the problem's dtype on its device (and ``{"steps":
    steps}`` if ``return_info``); hard pins are held.
    """
    lo, hi = _check_bounds(bounds)
    if int(steps) < 0 or not (math.isfinite(float(lr)) and float(lr) > 0):
        raise ValueError(f"`steps` must be >= 0 and `lr` > 0, got steps={steps}, lr={lr}.")
    w0 = _start_point(problem, init, (lo, hi))
    w = w0.to(torch.float64).numpy()
    if int(steps) > 0:
        hard = (~problem.free_mask()).numpy()
        diag, off, q, _ = problem._host_system
        w = _adam(diag, off, q, w, hard, (lo, hi), int(steps), float(lr))
    w = _to_device(torch.from_numpy(w).to(problem.p0.dtype), problem.p0.device)
    return (w, {"steps": int(steps)}) if return_info else w


def _adam(diag, off, q, w0, hard, bounds, steps: int, lr: float):
    """Adam's bias-corrected update on ``x^T Q x + 2 q^T x`` (tridiagonal Q), clipped to bounds, ``hard`` held."""
    (beta1, beta2), (lo, hi) = ADAM_BETAS, bounds
    w, m, v = w0.copy(), np.zeros_like(w0), np.zeros_like(w0)
    for step in range(1, steps + 1):
        g = 2 * (_tridiagonal_matvec(diag, off, w) + q)
        g[:, hard] = 0
        m = beta1 * m + (1 - beta1) * g
        v = beta2 * v + (1 - beta2) * g * g
        denom = np.sqrt(v) / math.sqrt(1 - beta2**step) + ADAM_EPS
        w = np.clip(w - lr / (1 - beta1**step) * m / denom, lo, hi)
        w[:, hard] = w0[:, hard]
    return w
