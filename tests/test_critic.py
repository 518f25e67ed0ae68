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


def _sampler_run(guidance, critic_fn=None, denoised_fn=None, prediction_type="epsilon"):
    from diffusers import DDIMScheduler

    from dpa_guidance import LongRangeSampler
    from dpa_guidance.testing import GaussianClassModel

    scheduler = DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type=prediction_type, clip_sample=False)
    model = GaussianClassModel(torch.tensor([[-1.0, 0.0], [1.0, 0.5]]), 16, prediction_type=prediction_type,
                               alphas_cumprod=scheduler.alphas_cumprod)
    sampler = LongRangeSampler(model, scheduler, segment_length=16, overlap=8, stitching="crossfade",
                               critic_fn=critic_fn, denoised_fn=denoised_fn)
    return sampler.sample(source=torch.tensor(0), target=torch.tensor(1), null=torch.tensor(-1), num_segments=5,
                          batch_size=2, feature_dim=2, guidance=guidance, num_inference_steps=10,
                          generator=torch.Generator().manual_seed(0), progress=False)


def _constant(x0, t):
    return 0 * x0.flatten(1).sum(-1) + 1.0


def _targetward(x0, t):
    """Prefers x0 near the target class's mean (1, 0.5)."""
    return -(x0 - torch.tensor([1.0, 0.5], dtype=x0.dtype)).pow(2).flatten(1).sum(-1)


@pytest.mark.parametrize("prediction_type", ["epsilon", "sample"])
def test_a_constant_critic_in_the_sampler_changes_nothing_for_mdpa_and_the_schedules(prediction_type):
    from dpa_guidance import ControlEnergyGuidance, ScheduleGuidance

    for make in (lambda **kw: ControlEnergyGuidance(**kw), lambda **kw: ScheduleGuidance("sine", **kw)):
        plain = _sampler_run(make(), prediction_type=prediction_type)
        with_critic = _sampler_run(make(critic_scale=3.0), _constant, prediction_type=prediction_type)
        if prediction_type == "sample":
            assert torch.equal(plain.sequence, with_critic.sequence)
        else:  # the schedules' x0 round trip rounds
            torch.testing.assert_close(plain.sequence, with_critic.sequence, rtol=1e-5, atol=1e-5)
        assert torch.equal(plain.weights, with_critic.weights)


def test_a_critic_moves_mdpas_weights_and_a_schedules_motion_toward_what_it_prefers():
    from dpa_guidance import ControlEnergyGuidance, ScheduleGuidance

    plain = _sampler_run(ControlEnergyGuidance())
    guided = _sampler_run(ControlEnergyGuidance(critic_scale=1.0), _targetward)
    assert guided.weights[0, :, 1:-1].mean() > plain.weights[0, :, 1:-1].mean() + 0.05  # from the same state
    assert guided.weights[:, :, 1:-1].mean() > plain.weights[:, :, 1:-1].mean() + 0.05
    sine, sine_dg = _sampler_run(ScheduleGuidance("sine")), _sampler_run(ScheduleGuidance("sine", critic_scale=1.0),
                                                                         _targetward)
    target = torch.tensor([1.0, 0.5])
    assert (sine_dg.sequence - target).pow(2).mean() < (sine.sequence - target).pow(2).mean()
    assert torch.equal(sine.weights, sine_dg.weights)


def test_the_guidance_interval_turns_cfg_off_outside_it():
    from dpa_guidance import ControlEnergyGuidance

    plain = _sampler_run(ControlEnergyGuidance(guidance_scale=2.0))
    everywhere = _sampler_run(ControlEnergyGuidance(guidance_scale=2.0, guidance_interval=(0.0, float("inf"))))
    nowhere = _sampler_run(ControlEnergyGuidance(guidance_scale=2.0, guidance_interval=(1e6, 1e7)))
    unguided = _sampler_run(ControlEnergyGuidance(guidance_scale=1.0))
    assert torch.equal(plain.sequence, everywhere.sequence)
    assert torch.equal(nowhere.sequence, unguided.sequence)
    assert (nowhere.guidance_scale == 1).all() and (plain.guidance_scale == 2).all()
    with pytest.raises(ValueError, match="`guidance_interval` must be None or"):
        ControlEnergyGuidance(guidance_interval=(2.0, 1.0))
    with pytest.raises(ValueError, match="`critic_scale` must be a finite number >= 0"):
        ControlEnergyGuidance(critic_scale=-1.0)


def test_a_two_argument_denoised_fn_gets_the_steps_timestep():
    from dpa_guidance import ControlEnergyGuidance

    seen = []

    def project(x0, t):
        seen.append(int(t))
        return x0

    result = _sampler_run(ControlEnergyGuidance(), denoised_fn=project)
    assert seen == result.timesteps.tolist()
