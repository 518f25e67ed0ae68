import math

import pytest
import torch
from conftest import CONVENTIONS, make_problem_tensors
from diffusers import DDIMScheduler

from dpa_guidance.conversions import NoiseLevel
from dpa_guidance.energy import MixingProblem, step_energy_scale


def direct_objective(x, U, A, Bt, abar, ptype, s, o, lam, ew, es, w, root=(), pin_weight=None, prior=0.0):
    """docs/method.md, written out term by term with explicit loops over segments."""
    a, g = math.sqrt(abar), math.sqrt(1 - abar)

    def eps_of(p):
        return {"epsilon": p, "sample": (x - a * p) / g, "v_prediction": a * p + g * x}[ptype]

    def x0_of(p):
        return {"epsilon": (x - g * p) / a, "sample": p, "v_prediction": a * x - g * p}[ptype]

    B, K, L = x.shape[:3]
    total = torch.zeros(B, dtype=x.dtype)
    P = torch.stack([U[:, k] + s * ((1 - w[:, k, None, None]) * (A[:, k] - U[:, k])
                                    + w[:, k, None, None] * (Bt[:, k] - U[:, k])) for k in range(K)], 1)
    u = eps_of(P) - eps_of(U)
    energy = sum((u[:, k] ** 2).mean((1, 2)) for k in range(K))
    total += ew * es * energy
    x0 = x0_of(P)
    if o > 0:
        for k in range(K - 1):
            tail = x0[:, k, L - o:].clone()
            head = x0[:, k + 1, :o].clone()
            for c in root:
                tail[..., c] -= tail[:, :1, c].clone()
                head[..., c] -= head[:, :1, c].clone()
            total += lam * ((tail - head) ** 2).mean((1, 2))
    if pin_weight is not None:
        total += pin_weight * (w[:, 0] ** 2 + (w[:, -1] - 1) ** 2)
    if prior:
        total += prior * ((w - torch.linspace(0, 1, K, dtype=w.dtype)) ** 2).sum(-1)
    return total, energy


@pytest.mark.parametrize("ptype", CONVENTIONS)
@pytest.mark.parametrize("root", [(), (0, 2)])
def test_objective_matches_direct_formula(ptype, root):
    x, U, A, Bt = make_problem_tensors()
    w = torch.rand(2, 4, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    p = MixingProblem(x, U, A, Bt, 0.37, prediction_type=ptype, guidance_scale=1.7, overlap=3, lam=0.8,
                      energy_weight=1.3, energy_scale=0.6, root_channels=root)
    expected, energy = direct_objective(x, U, A, Bt, 0.37, ptype, 1.7, 3, 0.8, 1.3, 0.6, w, root)
    torch.testing.assert_close(p.objective(w), expected)
    torch.testing.assert_close(p.energy(w), energy)


@pytest.mark.parametrize("ptype", CONVENTIONS)
def test_soft_pins_and_prior_match_direct_formula(ptype):
    x, U, A, Bt = make_problem_tensors(seed=3)
    w = torch.rand(2, 4, generator=torch.Generator().manual_seed(2), dtype=torch.float64) * 1.4 - 0.2
    p = MixingProblem(x, U, A, Bt, 0.8, prediction_type=ptype, overlap=2, lam=2.0, pin_weight=3.0,
                      prior_weight=0.5, root_channels=(1,))
    expected, _ = direct_objective(x, U, A, Bt, 0.8, ptype, 2.0, 2, 2.0, 1.0, 1.0, w, (1,), 3.0, 0.5)
    torch.testing.assert_close(p.objective(w), expected)


@pytest.mark.parametrize("ptype", CONVENTIONS)
@pytest.mark.parametrize("options", [{}, {"pin_weight": 2.0, "prior_weight": 0.3}, {"overlap": 0}])
def test_quadratic_form_equals_direct_evaluation(ptype, options):
    x, U, A, Bt = make_problem_tensors(B=3, K=5, seed=4)
    kwargs = {"overlap": 3, **options}
    es = torch.tensor([0.5, 1.0, 2.0])
    p = MixingProblem(x, U, A, Bt, torch.tensor([0.2, 0.5, 0.9]), prediction_type=ptype, lam=1.5,
                      energy_scale=es, root_channels=(0, 4), **kwargs)
    Q, q, c = p.quadratic()
    assert Q.dtype == torch.float64 and Q.shape == (3, 5, 5)
    torch.testing.assert_close(Q, Q.transpose(1, 2))
    off = torch.ones(5, 5, dtype=torch.bool).triu(2)
    assert (Q[:, off] == 0).all() and (Q[:, off.T] == 0).all()  # tridiagonal
    for seed in range(3):
        w = torch.randn(3, 5, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
        quad = torch.einsum("bi,bij,bj->b", w, Q, w) + 2 * (q * w).sum(-1) + c
        torch.testing.assert_close(quad, p.objective(w), rtol=1e-10, atol=1e-10)


def test_flow_problem_uses_sigma_and_matches_direct():
    x, U, A, Bt = make_problem_tensors(seed=5)
    sig = 0.3
    p = MixingProblem(x, U, A, Bt, prediction_type="flow", sigma=sig, overlap=2)
    w = torch.full((2, 4), 0.4, dtype=torch.float64)
    P = p.mixed(w)
    u = (1 - sig) * (P - U)  # eps = x + (1 - sigma) v
    torch.testing.assert_close(p.energy(w), (u ** 2).mean((2, 3)).sum(1))
    x0 = x - sig * P
    torch.testing.assert_close(p.x0(w), x0)
    with pytest.raises(ValueError, match="sigma"):
        MixingProblem(x, U, A, Bt, 0.5, prediction_type="flow")


def test_overlap_zero_has_no_overlap_cost():
    x, U, A, Bt = make_problem_tensors()
    p = MixingProblem(x, U, A, Bt, 0.5, overlap=0)
    assert torch.equal(p.overlap_cost(torch.rand(2, 4, dtype=torch.float64)), torch.zeros(2, dtype=torch.float64))


def test_root_alignment_ignores_global_displacement():
    x, U, A, Bt = make_problem_tensors(seed=6)
    base = MixingProblem(x, U, A, Bt, 0.5, overlap=3, root_channels=(0,))
    shifted_U, shifted_A, shifted_B = (t.clone() for t in (U, A, Bt))
    for t in (shifted_U, shifted_A, shifted_B):
        t[:, 2, :, 0] += 5.0  # move segment 2's root far away: x0 ("sample") moves with it
    moved = MixingProblem(x, shifted_U, shifted_A, shifted_B, 0.5, overlap=3, root_channels=(0,))
    w = torch.rand(2, 4, dtype=torch.float64)
    torch.testing.assert_close(base.overlap_cost(w), moved.overlap_cost(w))
    unaligned = MixingProblem(x, shifted_U, shifted_A, shifted_B, 0.5, overlap=3)
    assert (unaligned.overlap_cost(w) > base.overlap_cost(w) + 1).all()


def test_shift_alignment_makes_root_continuous_before_stitching():
    x, U, A, Bt = make_problem_tensors(seed=7)
    p = MixingProblem(x, U, A, Bt, 0.5, overlap=3, root_channels=(0,), root_alignment="shift",
                      stitching="copy")  # copied heads: the shift shows bit for bit
    w = torch.rand(2, 4, dtype=torch.float64)
    stitched = p.stitch(p.mixed(w))
    L = x.shape[2]
    for k in range(3):
        assert torch.equal(stitched[:, k + 1, :3], stitched[:, k, L - 3:])
        # the frame after the overlap continues from the shifted root: its offset to frame 0 is the model's own
        mixed = p.mixed(w)
        torch.testing.assert_close(stitched[:, k + 1, 3:, 1], mixed[:, k + 1, 3:, 1])


@pytest.mark.parametrize("eta", [0.0, 1.0])
def test_ddim_energy_weighting_is_the_squared_mean_shift(eta):
    sched = DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="epsilon", clip_sample=False)
    sched.set_timesteps(10)
    t, t_next = sched.timesteps[3], sched.timesteps[4]
    x = torch.randn(4, 6, dtype=torch.float64)
    eps = torch.randn_like(x)
    u = torch.randn_like(x)
    noise = torch.randn_like(x)
    step = lambda e: sched.step(e, t, x, eta=eta, variance_noise=noise).prev_sample  # noqa: E731
    shift = step(eps + u) - step(eps)
    abar, abar_next = sched.alphas_cumprod[t].double(), sched.alphas_cumprod[t_next].double()
    std = eta * ((1 - abar_next) / (1 - abar) * (1 - abar / abar_next)).sqrt()
    c_t = step_energy_scale("ddim", NoiseLevel.from_alpha_bar(abar), NoiseLevel.from_alpha_bar(abar_next), std)
    torch.testing.assert_close(shift.pow(2).mean(), c_t * u.pow(2).mean(), rtol=1e-6, atol=1e-12)
    kl = step_energy_scale("kl", NoiseLevel.from_alpha_bar(abar), NoiseLevel.from_alpha_bar(abar_next), std)
    torch.testing.assert_close(kl, c_t / (2 * std**2) if eta > 0 else c_t)


def test_bad_inputs_are_refused():
    x, U, A, Bt = make_problem_tensors()
    with pytest.raises(ValueError, match="overlap"):
        MixingProblem(x, U, A, Bt, 0.5, overlap=8)
    with pytest.raises(ValueError, match="overlap"):
        MixingProblem(x, U, A, Bt, 0.5, overlap=-1)
    with pytest.raises(ValueError, match="prediction_type"):
        MixingProblem(x, U, A, Bt, 0.5, prediction_type="score")
    with pytest.raises(ValueError, match="lam"):
        MixingProblem(x, U, A, Bt, 0.5, lam=-1.0)
    with pytest.raises(ValueError, match="energy_weight"):
        MixingProblem(x, U, A, Bt, 0.5, energy_weight=-0.1)
    with pytest.raises(ValueError, match="source"):
        MixingProblem(x, U, A[:, :3], Bt, 0.5)
    bad = U.clone()
    bad[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        MixingProblem(x, bad, A, Bt, 0.5)
    with pytest.raises(ValueError, match="root channel"):
        MixingProblem(x, U, A, Bt, 0.5, root_channels=(9,))
    with pytest.raises(ValueError, match="alpha_bar"):
        MixingProblem(x, U, A, Bt, 1.5)
    with pytest.raises(ValueError, match="pin index"):
        MixingProblem(x, U, A, Bt, 0.5, pins={7: 0.0})


@pytest.mark.parametrize("ptype", CONVENTIONS)
@pytest.mark.parametrize("overlap", [0, 3])
def test_evaluate_equals_direct_terms(ptype, overlap):
    x, U, A, Bt = make_problem_tensors(B=3, K=5, seed=8)
    p = MixingProblem(x, U, A, Bt, 0.6, prediction_type=ptype, overlap=overlap, lam=0.7, energy_scale=0.3,
                      root_channels=(2,), pin_weight=1.5, prior_weight=0.2)
    w = torch.rand(3, 5, generator=torch.Generator().manual_seed(9), dtype=torch.float64)
    energy, overlap_cost, objective = p.evaluate(w)
    torch.testing.assert_close(energy, p.energy(w))
    torch.testing.assert_close(overlap_cost, p.overlap_cost(w))
    torch.testing.assert_close(objective, p.objective(w))
