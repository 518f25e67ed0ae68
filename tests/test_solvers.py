import itertools

import numpy as np
import pytest
import torch
from conftest import make_problem_tensors
from scipy.optimize import minimize

from dpa_guidance import solve_adam, solve_exact
from dpa_guidance.energy import MixingProblem
from dpa_guidance.schedules import SCHEDULES, schedule_weights
from dpa_guidance.solvers import box_qp


def problem(seed=0, B=3, K=6, ptype="sample", **kw):
    x, U, A, Bt = make_problem_tensors(B=B, K=K, L=10, D=4, seed=seed)
    # a target far from the source makes the unconstrained optimum leave the box in places
    kwargs = dict(prediction_type=ptype, guidance_scale=2.0, overlap=4, lam=3.0, root_channels=(0,))
    kwargs.update(kw)
    return MixingProblem(x, U, A, Bt + 0.5, torch.tensor([0.3, 0.6, 0.9])[:B], **kwargs)


def scipy_minimum(p, lower, upper, w0):
    """Independent check: L-BFGS-B on the directly evaluated objective of each batch element."""
    out = []
    for b in range(p.batch_size):
        free = (lower[b] < upper[b]).numpy()

        def f(v, b=b, free=free):
            w = w0[b].clone()
            w[free] = torch.tensor(v)
            full = w0.clone()
            full[b] = w
            return p.objective(full)[b].item()
        res = minimize(f, w0[b][free].numpy(), method="L-BFGS-B",
                       bounds=list(zip(lower[b][free].numpy(), upper[b][free].numpy())),
                       options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 2000})
        out.append(res.fun)
    return np.array(out)


@pytest.mark.parametrize("ptype", ["epsilon", "sample", "v_prediction"])
@pytest.mark.parametrize("trust_region", [None, 0.2, 0.05])
def test_exact_is_optimal_against_independent_solver(ptype, trust_region):
    p = problem(ptype=ptype)
    w, info = solve_exact(p, trust_region=trust_region, return_info=True)
    ramp = torch.linspace(0, 1, 6, dtype=torch.float64).expand(3, 6).clone()
    lower, upper = torch.zeros_like(ramp), torch.ones_like(ramp)
    if trust_region is not None:
        lower, upper = (ramp - trust_region).clamp(0, 1), (ramp + trust_region).clamp(0, 1)
    lower[:, [0, -1]] = upper[:, [0, -1]] = ramp[:, [0, -1]]
    reference = scipy_minimum(p, lower, upper, ramp)
    J = p.objective(w).numpy()
    assert np.all(J <= reference + 1e-9 * np.maximum(1, np.abs(reference)))
    assert (info["kkt_residual"] < 1e-8).all()


def brute_force(p, lower, upper):
    """Enumerate every assignment of each free weight to {lower, upper, interior} and solve exactly."""
    Q, q, c = p.quadratic()
    best = torch.full((p.batch_size,), float("inf"), dtype=torch.float64)
    K = p.num_segments
    for b in range(p.batch_size):
        free_idx = [k for k in range(K) if lower[b, k] < upper[b, k]]
        for states in itertools.product(range(3), repeat=len(free_idx)):
            w = lower[b].clone()
            interior = [k for k, s in zip(free_idx, states) if s == 2]
            for k, s in zip(free_idx, states):
                w[k] = lower[b, k] if s == 0 else upper[b, k]
            if interior:
                fixed = [k for k in range(K) if k not in interior]
                rhs = -(q[b, interior] + Q[b][interior][:, fixed] @ w[fixed])
                w[interior] = torch.linalg.solve(Q[b][interior][:, interior], rhs)
            if (w < lower[b] - 1e-12).any() or (w > upper[b] + 1e-12).any():
                continue
            best[b] = min(best[b], (w @ Q[b] @ w + 2 * q[b] @ w + c[b]).item())
    return best


@pytest.mark.parametrize("seed", range(4))
def test_exact_matches_brute_force_on_small_problems(seed):
    p = problem(seed=seed, K=5, lam=10.0)
    for trust_region in (None, 0.15):
        w = solve_exact(p, trust_region=trust_region)
        ramp = torch.linspace(0, 1, 5, dtype=torch.float64).expand(3, 5).clone()
        lo = torch.zeros_like(ramp) if trust_region is None else (ramp - trust_region).clamp(0, 1)
        hi = torch.ones_like(ramp) if trust_region is None else (ramp + trust_region).clamp(0, 1)
        lo[:, [0, -1]] = hi[:, [0, -1]] = ramp[:, [0, -1]]
        torch.testing.assert_close(p.objective(w), brute_force(p, lo, hi), rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("seed", range(3))
def test_exact_stays_in_bounds_trust_region_and_keeps_pins(seed):
    p = problem(seed=seed, K=8)
    init = torch.rand(3, 8, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    w = solve_exact(p, bounds=(0.1, 0.9), trust_region=0.1, init=init)
    free = slice(1, -1)
    assert (w[:, free] >= 0.1 - 1e-15).all() and (w[:, free] <= 0.9 + 1e-15).all()
    start = init.clamp(0.1, 0.9)
    assert ((w[:, free] - start[:, free]).abs() <= 0.1 + 1e-12).all()
    assert (w[:, 0] == 0).all() and (w[:, -1] == 1).all()


def test_soft_pins_are_free_variables_pulled_to_their_values():
    weak = solve_exact(problem(pin_weight=1e-6), trust_region=None)
    strong = solve_exact(problem(pin_weight=1e6), trust_region=None)
    assert (strong[:, 0].abs() < 1e-3).all() and ((strong[:, -1] - 1).abs() < 1e-3).all()
    assert (weak[:, 0].abs() > strong[:, 0].abs()).any()


@pytest.mark.parametrize("seed", range(3))
def test_exact_with_adams_reach_is_never_worse_than_adam(seed):
    p = problem(seed=seed, K=6, ptype="epsilon")
    init = torch.linspace(0, 1, 6, dtype=torch.float64)
    w_adam = solve_adam(p, steps=20, lr=0.01)
    reach = (w_adam - init).abs().max().item()
    w_exact = solve_exact(p, trust_region=max(reach, 1e-6))
    assert (p.objective(w_exact) <= p.objective(w_adam) + 1e-12).all()
    assert (w_adam[:, 0] == 0).all() and (w_adam[:, -1] == 1).all()
    assert reach <= 0.22  # 20 steps of lr 0.01: Adam's per-coordinate reach


def test_global_minimiser_beats_every_heuristic_at_the_same_state():
    for seed in range(3):
        p = problem(seed=seed, K=7)
        J_exact = p.objective(solve_exact(p, trust_region=None))
        for name in SCHEDULES:
            w = schedule_weights(name, 7, dtype=torch.float64).expand(3, 7)
            assert (J_exact <= p.objective(w) + 1e-12).all(), name


def test_box_qp_handles_singular_and_fixed_coordinates():
    Q = torch.zeros(2, 4, 4, dtype=torch.float64)
    q = torch.zeros(2, 4, dtype=torch.float64)
    x0 = torch.rand(2, 4, dtype=torch.float64)
    x, info = box_qp(Q, q, torch.zeros(2, 4, dtype=torch.float64), torch.ones(2, 4, dtype=torch.float64), x0)
    torch.testing.assert_close(x, x0)  # nothing to gain: stays at the start
    Q = torch.eye(3, dtype=torch.float64).expand(1, 3, 3)
    q = torch.tensor([[-5.0, 5.0, -0.25]], dtype=torch.float64)  # unconstrained optimum (5, -5, 0.25)
    lo, hi = torch.zeros(1, 3, dtype=torch.float64), torch.ones(1, 3, dtype=torch.float64)
    lo[0, 2] = hi[0, 2] = 0.7
    x, _ = box_qp(Q, q, lo, hi, torch.full((1, 3), 0.5, dtype=torch.float64))
    torch.testing.assert_close(x, torch.tensor([[1.0, 0.0, 0.7]], dtype=torch.float64))


def test_box_qp_refuses_a_non_tridiagonal_matrix():
    Q = torch.ones(1, 3, 3, dtype=torch.float64)
    bounds = torch.zeros(1, 3, dtype=torch.float64), torch.ones(1, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="tridiagonal"):
        box_qp(Q, torch.zeros(1, 3, dtype=torch.float64), *bounds, torch.zeros(1, 3, dtype=torch.float64))


def test_solvers_refuse_bad_settings():
    p = problem()
    with pytest.raises(ValueError, match="bounds"):
        solve_exact(p, bounds=(1.0, 0.0))
    with pytest.raises(ValueError, match="trust_region"):
        solve_exact(p, trust_region=-0.1)
    with pytest.raises(ValueError, match="init"):
        solve_exact(p, init=torch.zeros(5))
    with pytest.raises(ValueError, match="lr"):
        solve_adam(p, lr=0.0)


@pytest.mark.parametrize("kwargs", [{}, {"pin_weight": 2.0, "prior_weight": 0.3}, {"junction_weight": 0.5}])
def test_adam_is_torchs_adam_on_the_objective_by_autograd(kwargs):
    p = problem(seed=4, K=6, ptype="v_prediction", **kwargs)  # float64 tensors: the two differ by rounding only
    w0 = torch.linspace(0, 1, 6, dtype=torch.float64).expand(3, 6).clone()
    hard = ~p.free_mask()
    w = w0.clone().requires_grad_(True)
    optimizer = torch.optim.Adam([w], lr=0.02)
    for _ in range(15):  # the paper's loop, written out with torch's Adam
        optimizer.zero_grad()
        p.objective(w).sum().backward()
        w.grad[:, hard] = 0
        optimizer.step()
        with torch.no_grad():
            w.clamp_(0, 1)
            w[:, hard] = w0[:, hard]
    torch.testing.assert_close(solve_adam(p, steps=15, lr=0.02), w.detach(), rtol=0, atol=1e-9)
