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
    increasing: torch.Tensor | None = None,
):
    """The exact minimiser of J over the box intersected with the trust region around ``init``.

    Args:
        problem: the step's :class:`MixingProblem`.
        bounds: box for the weights, default [0, 1].
        trust_region: radius ``r`` of ``|w - w_init| <= r`` (default 0.2, about the reach of 20 Adam
            steps of lr 0.01); ``None`` gives the global minimiser over the box.
        init: start and trust-region centre, (K,) or (B, K); default the linear ramp.
        return_info: also return solver diagnostics (host tensors).
        increasing: (K - 1,) bool, the consecutive pairs held in order, ``w_k <= w_{k+1}`` (the paper's
            progressive transformation; :func:`order_pairs` gives a layout's). ``init`` must respect it.
            The problem then leaves the box and is solved by :func:`ordered_qp`, exactly still.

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
    if increasing is not None:
        # the box's minimiser is the ordered one wherever it is in order already; the rest are solved again
        pairs = _check_increasing(increasing, w0.shape[1])
        again = np.flatnonzero((np.diff(w, axis=1)[:, pairs] < 0).any(-1))
        if len(again):
            w[again], more = ordered_qp(_dense_tridiagonal(diag[again], off[again]), q[again], lower[again],
                                        upper[again], w0[again], pairs)
            iterations[again] += more
            info["iterations"] = torch.as_tensor(iterations)
        info["order_active"] = torch.as_tensor(np.isin(np.arange(len(w)), again))
    if trust_region is not None:
        at_edge = ((w <= lower) & (lower > lo)) | ((w >= upper) & (upper < hi))
        info["trust_region_active"] = torch.as_tensor((at_edge & ~hard).sum(-1))
    w = _to_device(torch.from_numpy(w).to(problem.p0.dtype), problem.p0.device)
    return (w, info) if return_info else w


def order_pairs(positions: torch.Tensor) -> torch.Tensor:
    """(K - 1,) bool: the consecutive pairs a progressive transition keeps in order, where the positions rise.

    ``positions`` are the layout's (:func:`~dpa_guidance.timeline.segment_positions`): along a timeline each new
    interval starts afresh at its waypoint.
    """
    positions = torch.as_tensor(positions)
    return positions[1:] > positions[:-1]


def _check_increasing(increasing, num_segments: int) -> np.ndarray:
    mask = np.asarray(torch.as_tensor(increasing).detach().cpu(), dtype=bool)
    if mask.shape != (num_segments - 1,):
        raise ValueError(f"`increasing` must be ({num_segments - 1},) bool (one per consecutive pair of segments), "
                         f"got shape {mask.shape}.")
    return mask


def _dense_tridiagonal(diag: np.ndarray, off: np.ndarray) -> np.ndarray:
    """(B, n, n) from a tridiagonal's diagonal (B, n) and off-diagonal (B, n - 1)."""
    B, n = diag.shape
    Q = np.zeros((B, n, n))
    Q[:, np.arange(n), np.arange(n)] = diag
    Q[:, np.arange(n - 1), np.arange(1, n)] = off
    Q[:, np.arange(1, n), np.arange(n - 1)] = off
    return Q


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


# ------------------------------------------------------------------------- the order constraint


def ordered_qp(
    Q: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, x0: np.ndarray, increasing: np.ndarray,
    max_iter: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Minimise ``x^T Q x + 2 q^T x`` over the box with ``x_i <= x_{i+1}`` wherever ``increasing[i]``, exactly.

    A primal active-set method (Nocedal & Wright 2006, Algorithm 16.3), one batch element at a time: each
    iteration solves the equality-constrained problem of its working set (a KKT system of at most 3n rows),
    steps to the first blocking constraint or drops the constraint of the most negative multiplier. It ends
    in finitely many iterations at the exact minimiser of the strictly convex problem (a proximal ridge
    makes a semi-definite Q strictly convex, as in :func:`box_qp`).

    Args:
        Q: (B, n, n) symmetric positive semi-definite.
        q: (B, n).
        lower: (B, n) lower bounds; ``lower == upper`` fixes a coordinate.
        upper: (B, n) upper bounds.
        x0: (B, n) feasible start: inside the box and nondecreasing where ``increasing``.
        increasing: (n - 1,) bool, the consecutive pairs that may not decrease.
        max_iter: iteration cap per element, default ``10 n + 20``.

    Returns:
        The minimiser (B, n) and the iterations (B,), float64 and int64 NumPy arrays.
    """
    B, n = q.shape
    increasing = np.asarray(increasing, dtype=bool)
    if increasing.shape != (n - 1,):
        raise ValueError(f"`increasing` must be ({n - 1},) bool, got shape {increasing.shape}.")
    if not (np.isfinite(Q).all() and np.isfinite(q).all()):
        raise NonFiniteSystem("the ordered QP's system holds NaN or inf (are the model's predictions finite?).")
    slack = 1e-12 * np.maximum(1.0, np.abs(upper - lower))
    x0 = np.asarray(x0, dtype=np.float64)
    if ((x0 < lower - slack) | (x0 > upper + slack)).any() or (np.diff(x0, axis=1)[:, increasing] < -1e-12).any():
        raise ValueError("the start of the ordered QP must lie in the box and be nondecreasing where ordered.")
    A, b_of = _ordered_constraints(n, increasing)
    out, iterations = np.empty_like(x0), np.zeros(B, dtype=np.int64)
    for i in range(B):
        ridge = _RIDGE * max(np.abs(np.diagonal(Q[i])).max(), np.finfo(np.float64).tiny)
        H = Q[i] + ridge * np.eye(n)
        c = q[i] - ridge * x0[i]
        out[i], iterations[i] = _active_set(H, c, A, b_of(lower[i], upper[i]), lower[i] >= upper[i],
                                            np.clip(x0[i], lower[i], upper[i]), max_iter or 10 * n + 20)
    return out, iterations


def _ordered_constraints(n: int, increasing: np.ndarray):
    """Rows ``A x <= b``: the n upper bounds, the n lower bounds, then ``x_i - x_{i+1} <= 0`` per ordered pair."""
    pairs = np.flatnonzero(increasing)
    order = np.zeros((len(pairs), n))
    order[np.arange(len(pairs)), pairs] = 1.0
    order[np.arange(len(pairs)), pairs + 1] = -1.0
    A = np.concatenate([np.eye(n), -np.eye(n), order])

    def b_of(lower, upper):
        return np.concatenate([upper, -lower, np.zeros(len(pairs))])

    return A, b_of


def _active_set(H, c, A, b, fixed, x, max_iter: int) -> tuple[np.ndarray, int]:
    """Nocedal & Wright's Algorithm 16.3 on ``1/2 x^T (2H) x + (2c)^T x`` from the feasible x."""
    n = len(x)
    working = list(np.flatnonzero(fixed))  # a fixed coordinate's upper bound, held as an equality throughout
    equalities = set(working)
    scale = max(np.abs(H).max(), np.abs(c).max(), 1.0)
    for iteration in range(1, max_iter + 1):
        g = H @ x + c
        # 1. the step p of the working set's equality-constrained problem, and its multipliers
        Aw = A[working]
        m = len(working)
        kkt = np.zeros((n + m, n + m))
        kkt[:n, :n], kkt[:n, n:], kkt[n:, :n] = H, Aw.T, Aw
        solution = np.linalg.solve(kkt, np.concatenate([-g, np.zeros(m)]))
        p, multipliers = solution[:n], solution[n:]
        if np.abs(p).max() <= 1e-13 * max(1.0, np.abs(x).max()):
            # 2. stationary on the working set: optimal when no inequality's multiplier is negative
            free = [j for j in range(m) if working[j] not in equalities]
            if not free or multipliers[free].min() >= -1e-12 * scale:
                return x, iteration
            working.pop(free[int(np.argmin(multipliers[free]))])
            continue
        # 3. the longest step along p that keeps every constraint outside the working set
        rate = A @ p
        room = b - A @ x
        blocking = [j for j in np.flatnonzero(rate > 1e-15) if j not in working]
        alpha, stop = 1.0, None
        for j in blocking:
            length = max(room[j], 0.0) / rate[j]
            if length < alpha:
                alpha, stop = length, j
        x = x + alpha * p
        if stop is not None:
            working.append(int(stop))
    warnings.warn("ordered_qp stopped at its iteration cap before the optimality conditions held.",
                  RuntimeWarning, stacklevel=3)
    return x, max_iter
