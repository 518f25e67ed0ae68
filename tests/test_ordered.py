"""The order constraint on M-DPA's weights: the exact solver against brute force, and its layout."""
import itertools

import numpy as np
import pytest
import torch
from test_solvers import problem

from dpa_guidance import solve_exact
from dpa_guidance.solvers import order_pairs, ordered_qp
from dpa_guidance.timeline import segment_positions


def random_qp(rng, n):
    """A convex QP whose unconstrained minimiser is far from ordered (the constraints bind)."""
    M = rng.normal(size=(n + 2, n))
    Q = M.T @ M + 0.05 * np.eye(n)
    target = rng.uniform(-0.3, 1.3, size=n)[::-1].copy()  # decreasing on average
    return Q, -Q @ target


def brute_force(Q, q, lower, upper, increasing):
    """Every subset of the constraints held as equalities: the best feasible stationary point is the minimum."""
    n = len(q)
    rows = [(np.eye(n)[i], upper[i]) for i in range(n)] + [(-np.eye(n)[i], -lower[i]) for i in range(n)]
    rows += [(np.eye(n)[i] - np.eye(n)[i + 1], 0.0) for i in range(n - 1) if increasing[i]]
    best, best_x = np.inf, None
    for size in range(0, n + 1):
        for subset in itertools.combinations(range(len(rows)), size):
            A = np.array([rows[j][0] for j in subset]).reshape(size, n)
            b = np.array([rows[j][1] for j in subset])
            kkt = np.block([[Q, A.T], [A, np.zeros((size, size))]])
            try:
                x = np.linalg.solve(kkt, np.concatenate([-q, b]))[:n]
            except np.linalg.LinAlgError:
                continue
            feasible = all(r @ x <= v + 1e-9 for r, v in rows)
            value = x @ Q @ x + 2 * q @ x
            if feasible and value < best:
                best, best_x = value, x
    return best, best_x


@pytest.mark.parametrize("seed", range(8))
def test_ordered_qp_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = 4
    Q, q = random_qp(rng, n)
    lower, upper = np.zeros(n), np.ones(n)
    if seed % 2:  # a trust region around the ramp, the ends pinned
        ramp = np.linspace(0, 1, n)
        lower, upper = np.clip(ramp - 0.3, 0, 1), np.clip(ramp + 0.3, 0, 1)
        lower[[0, -1]] = upper[[0, -1]] = ramp[[0, -1]]
    increasing = rng.uniform(size=n - 1) < 0.8 if seed > 3 else np.ones(n - 1, dtype=bool)
    start = np.clip(np.linspace(0, 1, n), lower, upper)
    x, iterations = ordered_qp(Q[None], q[None], lower[None], upper[None], start[None], increasing)
    best, best_x = brute_force(Q, q, lower, upper, increasing)
    value = x[0] @ Q @ x[0] + 2 * q @ x[0]
    assert value <= best + 1e-10 * max(1.0, abs(best))
    np.testing.assert_allclose(x[0], best_x, atol=1e-8)
    assert (np.diff(x[0])[increasing] >= -1e-12).all()
    assert (x[0] >= lower - 1e-12).all() and (x[0] <= upper + 1e-12).all()


def test_order_changes_nothing_where_the_box_solution_is_already_ordered():
    p = problem(B=3, K=6)
    free = solve_exact(p, trust_region=0.05)  # a small trust region around the ramp keeps the order
    assert (free.diff(dim=1) >= 0).all()
    ordered = solve_exact(p, trust_region=0.05, increasing=torch.ones(5, dtype=torch.bool))
    torch.testing.assert_close(ordered, free, atol=1e-9, rtol=0)


def test_ordered_exact_solution_is_ordered_and_no_worse_than_the_sorted_box_solution():
    p = problem(B=3, K=6, lam=30.0)
    box = solve_exact(p, trust_region=None)
    ordered = solve_exact(p, trust_region=None, increasing=torch.ones(5, dtype=torch.bool))
    assert (ordered.diff(dim=1) >= -1e-12).all()
    # the box solution, sorted, is one ordered feasible point (the pins 0 and 1 are the extremes)
    sorted_box, _ = box.sort(dim=1)
    assert (p.objective(ordered) <= p.objective(sorted_box) + 1e-9).all()
    assert (p.objective(ordered) >= p.objective(box) - 1e-9).all()


def test_ordered_start_must_respect_the_order():
    p = problem(B=1, K=4)
    with pytest.raises(ValueError, match="nondecreasing"):
        solve_exact(p, init=torch.tensor([0.0, 0.8, 0.2, 1.0]), increasing=torch.ones(3, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"`increasing` must be \(3,\)"):
        solve_exact(p, increasing=torch.ones(4, dtype=torch.bool))


def test_order_pairs_restart_at_a_timelines_waypoints():
    positions = segment_positions({0: 0.0, 3: 0.0, 6: 1.0}, 7)
    assert order_pairs(positions).tolist() == [True, True, False, True, True, True]
    assert order_pairs(segment_positions(None, 5)).all()


def _sample(order, num_segments=7, **guidance):
    from diffusers import DDIMScheduler

    from dpa_guidance import ControlEnergyGuidance, LongRangeSampler
    from dpa_guidance.testing import GaussianClassModel

    scheduler = DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="epsilon", clip_sample=False)
    model_fn = GaussianClassModel(torch.tensor([[-1.0, 0.0], [1.0, 0.5]]), 16, prediction_type="epsilon",
                                  alphas_cumprod=scheduler.alphas_cumprod)
    sampler = LongRangeSampler(model_fn, scheduler, segment_length=16, overlap=8, stitching="crossfade")
    return sampler.sample(source=torch.tensor(0), target=torch.tensor(1), null=torch.tensor(-1),
                          num_segments=num_segments, batch_size=2, feature_dim=2,
                          guidance=ControlEnergyGuidance(guidance_scale=2.0, lam=1.0, order=order, **guidance),
                          num_inference_steps=20, generator=torch.Generator().manual_seed(0), progress=False)


def test_increasing_order_keeps_every_steps_weights_in_order_where_the_free_ones_turn_back():
    free, ordered = _sample("none"), _sample("increasing")
    assert (free.weights.diff(dim=-1) < -1e-6).any()  # the unconstrained optimiser turns back somewhere
    assert (ordered.weights.diff(dim=-1) >= 0).all()
    assert torch.isfinite(ordered.sequence).all()


def test_order_is_configuration_and_refused_where_it_cannot_be_solved_exactly():
    from dpa_guidance import ControlEnergyGuidance

    guider = ControlEnergyGuidance(order="increasing")
    assert ControlEnergyGuidance.from_config(guider.config).config.order == "increasing"
    with pytest.raises(ValueError, match="`order` must be one of"):
        ControlEnergyGuidance(order="decreasing")
    for bad in (dict(solver="adam"), dict(init="uniform")):
        with pytest.raises(ValueError, match="solver='exact'"):
            ControlEnergyGuidance(order="increasing", **bad)
