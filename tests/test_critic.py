"""The critic's term: a finite difference of the critic along w, the exact solver still optimal with it."""
import pytest
import torch
from test_solvers import brute_force, problem

from dpa_guidance import solve_exact
from dpa_guidance.critic import critic_linear_term, discriminator_guidance


class QuadraticCritic(torch.nn.Module):
    """An analytic log density ratio, smooth and not linear: ``-|x0 - m|^2 / 2 + sin(x0).sum()``."""

    def __init__(self, mean):
        super().__init__()
        self.mean = mean

    def forward(self, x0, t):
        return (-(x0 - self.mean).pow(2) / 2 + torch.sin(x0)).flatten(1).sum(-1)


@pytest.mark.parametrize("ptype", ["epsilon", "sample", "v_prediction"])
def test_the_critics_linear_term_is_its_finite_difference_along_w(ptype):
    p = problem(ptype=ptype, B=2, K=5)
    critic = QuadraticCritic(0.3)
    w = torch.linspace(0, 1, 5, dtype=torch.float64).expand(2, 5).clone()
    linear = critic_linear_term(p, critic, w, torch.tensor(500), scale=2.0)
    t = torch.full((10,), 500)
    for k in range(5):
        h = 1e-6
        up, down = w.clone(), w.clone()
        up[:, k] += h
        down[:, k] -= h
        diff = (critic(p.x0(up).flatten(0, 1), t).reshape(2, 5).sum(-1)
                - critic(p.x0(down).flatten(0, 1), t).reshape(2, 5).sum(-1)) / (2 * h)
        torch.testing.assert_close(linear[:, k], -2.0 * diff, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_exact_solver_stays_optimal_with_the_critics_term(seed):
    base = problem(seed=seed, K=5, lam=10.0)
    w0 = torch.linspace(0, 1, 5, dtype=torch.float64).expand(3, 5).clone()
    linear = critic_linear_term(base, QuadraticCritic(-0.2), w0, torch.tensor(300), scale=0.5)
    p = problem(seed=seed, K=5, lam=10.0, linear=linear)
    torch.testing.assert_close(p.objective(w0) - base.objective(w0), (linear * w0).sum(-1))
    for trust_region in (None, 0.15):
        w = solve_exact(p, trust_region=trust_region)
        lo = torch.zeros_like(w0) if trust_region is None else (w0 - trust_region).clamp(0, 1)
        hi = torch.ones_like(w0) if trust_region is None else (w0 + trust_region).clamp(0, 1)
        lo[:, [0, -1]] = hi[:, [0, -1]] = w0[:, [0, -1]]
        torch.testing.assert_close(p.objective(w), brute_force(p, lo, hi), rtol=1e-10, atol=1e-10)
        assert not torch.equal(w, solve_exact(base, trust_region=trust_region))  # the term moved the weights


def test_a_constant_critic_changes_nothing():
    p = problem(B=2, K=4)
    w0 = torch.linspace(0, 1, 4, dtype=torch.float64).expand(2, 4).clone()

    def constant(x0, t):
        return 0 * x0.flatten(1).sum(-1) + 3.0

    linear = critic_linear_term(p, constant, w0, torch.tensor(10), scale=5.0)
    assert torch.equal(linear, torch.zeros(2, 4, dtype=torch.float64))
    x0 = p.x0(w0)
    assert torch.equal(discriminator_guidance(x0, constant, torch.tensor(10), 5.0, 0.7), x0)


def test_a_critic_must_score_each_segment():
    p = problem(B=2, K=4)
    w0 = torch.linspace(0, 1, 4, dtype=torch.float64).expand(2, 4).clone()
    with pytest.raises(ValueError, match=r"one log density ratio per segment, \(8,\)"):
        critic_linear_term(p, lambda x0, t: x0.sum(), w0, torch.tensor(10), scale=1.0)
    with pytest.raises(ValueError, match="`linear` must be"):
        problem(B=2, K=4, linear=torch.zeros(3))
