"""The eps / x0 / v / flow maps and the scheduler noise levels against diffusers' own, in float64."""

import pytest
import torch
from diffusers import DDIMScheduler, DDPMScheduler, DPMSolverMultistepScheduler, FlowMatchEulerDiscreteScheduler

from dpa_guidance.conversions import (
    PREDICTION_TYPES,
    NoiseLevel,
    from_x0,
    scheduler_levels,
    to_eps,
    to_x0,
)

ATOL = 1e-6
SHAPE = (4, 6, 3)


def draws(n=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(SHAPE, generator=g, dtype=torch.float64) for _ in range(n)]


def test_v_prediction_matches_ddpm_get_velocity():
    sched = DDPMScheduler(beta_schedule="squaredcos_cap_v2")
    x0, eps, _ = draws()
    t = torch.tensor([0, 250, 700, 999])
    x_t = sched.add_noise(x0, eps, t)
    v = sched.get_velocity(x0, eps, t)
    level = NoiseLevel.from_alpha_bar(sched.alphas_cumprod[t].double())
    torch.testing.assert_close(from_x0(x0, x_t, "v_prediction", level), v, rtol=0, atol=ATOL)
    torch.testing.assert_close(to_x0(v, x_t, "v_prediction", level), x0, rtol=0, atol=ATOL)
    torch.testing.assert_close(to_eps(v, x_t, "v_prediction", level), eps, rtol=0, atol=ATOL)


def float64_schedule(sched):
    """Make a scheduler compute in float64 (diffusers keeps its tables in float32)."""
    if hasattr(sched, "alphas_cumprod"):
        sched.alphas_cumprod = sched.alphas_cumprod.double()
    if hasattr(sched, "sigmas"):
        sched.sigmas = sched.sigmas.double()
    return sched


@pytest.mark.parametrize("ptype", ["epsilon", "sample", "v_prediction"])
@pytest.mark.parametrize("spacing", ["leading", "trailing", "linspace"])
def test_x0_matches_ddim_pred_original_sample(ptype, spacing):
    sched = DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type=ptype, clip_sample=False,
                          timestep_spacing=spacing)
    sched.set_timesteps(7)
    float64_schedule(sched)
    out, x_t, _ = draws()
    for i, t in enumerate(sched.timesteps):
        expected = sched.step(out, t, x_t, eta=0.0).pred_original_sample
        level = scheduler_levels(sched, i).level
        torch.testing.assert_close(to_x0(out, x_t, ptype, level), expected, rtol=0, atol=ATOL)


@pytest.mark.parametrize("ptype", ["epsilon", "sample", "v_prediction"])
def test_x0_matches_dpm_solver_convert_model_output(ptype):
    sched = DPMSolverMultistepScheduler(prediction_type=ptype)
    sched.set_timesteps(6)
    float64_schedule(sched)
    out, x_t, _ = draws()
    for i in range(len(sched.timesteps)):
        sched._step_index = i  # convert_model_output reads the step from this counter
        level = scheduler_levels(sched, i).level
        torch.testing.assert_close(to_x0(out, x_t, ptype, level), sched.convert_model_output(out, sample=x_t),
                                   rtol=0, atol=ATOL)


def test_flow_x0_matches_dpm_solver_flow_prediction():
    sched = DPMSolverMultistepScheduler(prediction_type="flow_prediction", use_flow_sigmas=True, flow_shift=3.0)
    sched.set_timesteps(5)
    float64_schedule(sched)
    v, x_t, _ = draws()
    for i in range(len(sched.timesteps)):
        sched._step_index = i
        level = scheduler_levels(sched, i).level
        torch.testing.assert_close(to_x0(v, x_t, "flow", level), sched.convert_model_output(v, sample=x_t),
                                   rtol=0, atol=ATOL)


def test_flow_maps_and_the_euler_step():
    sched = FlowMatchEulerDiscreteScheduler(shift=2.0)
    sched.set_timesteps(6)
    v, x_t, _ = draws()
    for i, t in enumerate(sched.timesteps):
        levels = scheduler_levels(sched, i)
        sigma = sched.sigmas[i].double()
        x0, eps = to_x0(v, x_t, "flow", levels.level), to_eps(v, x_t, "flow", levels.level)
        torch.testing.assert_close(x0, x_t - sigma * v, rtol=0, atol=1e-12)  # x0 = x - sigma v
        torch.testing.assert_close(eps - x0, v, rtol=0, atol=1e-12)  # v = eps - x0
        # Euler: x + (sigma' - sigma) v = (1 - sigma') x0 + sigma' eps (the step computes in float32)
        nxt = levels.level_next
        expected = sched.step(v, t, x_t).prev_sample
        torch.testing.assert_close(nxt.alpha * x0 + nxt.sigma * eps, expected, rtol=0, atol=ATOL)


@pytest.mark.parametrize("ptype", PREDICTION_TYPES)
def test_from_x0_inverts_to_x0(ptype):
    pred, x_t, _ = draws()
    level = NoiseLevel.from_flow_sigma(0.3) if ptype == "flow" else NoiseLevel.from_alpha_bar(0.4)
    torch.testing.assert_close(from_x0(to_x0(pred, x_t, ptype, level), x_t, ptype, level), pred)


@pytest.mark.parametrize("spacing", ["leading", "linspace"])
def test_ddim_levels_follow_the_step_and_its_variance(spacing):
    sched = DDIMScheduler(beta_schedule="squaredcos_cap_v2", timestep_spacing=spacing, set_alpha_to_one=False)
    sched.set_timesteps(9)
    for i, t in enumerate(sched.timesteps):
        levels = scheduler_levels(sched, i, eta=1.0)
        prev = int(t) - 1000 // 9
        abar_prev = sched.alphas_cumprod[prev] if prev >= 0 else sched.final_alpha_cumprod
        assert levels.level_next.alpha.item() == pytest.approx(abar_prev.double().sqrt().item(), abs=1e-12)
        variance = sched._get_variance(t, torch.tensor(prev)).double()
        assert levels.noise_std.item() == pytest.approx(variance.sqrt().item(), abs=1e-6)
        assert scheduler_levels(sched, i, eta=0.0).noise_std.item() == 0.0


def test_ddpm_levels_use_its_posterior_variance():
    sched = DDPMScheduler(beta_schedule="squaredcos_cap_v2")
    sched.set_timesteps(8)
    for i, t in enumerate(sched.timesteps):
        std = scheduler_levels(sched, i).noise_std.item()
        assert std == pytest.approx(sched._get_variance(t).double().sqrt().item(), abs=1e-6)


def test_levels_before_set_timesteps_and_out_of_range_are_refused():
    with pytest.raises(ValueError, match="set_timesteps"):
        scheduler_levels(DPMSolverMultistepScheduler(), 0)
    with pytest.raises(ValueError, match="set_timesteps"):
        scheduler_levels(FlowMatchEulerDiscreteScheduler(), 0)
    sched = DDIMScheduler()
    sched.set_timesteps(4)
    with pytest.raises(ValueError, match="step"):
        scheduler_levels(sched, 4)
