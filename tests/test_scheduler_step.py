"""`dpa_guidance.scheduler_step`: no NaN the model did not make, at any step count; every other step's bits kept."""

import pytest
import torch
from diffusers import DDIMScheduler, DDPMScheduler, DPMSolverMultistepScheduler, FlowMatchEulerDiscreteScheduler

from dpa_edge.generation.preset import edge_scheduler
from dpa_guidance import ControlEnergyGuidance, LongRangeSampler, ScheduleGuidance
from dpa_guidance.scheduler_step import NonFiniteStep, ddim_direction_term, guarded_step
from dpa_guidance.testing import NULL_CLASS, GaussianClassModel

L, D = 6, 2
MEANS = torch.tensor([[-1.0, 0.5], [1.0, -0.5]])
# name: (scheduler factory, the model's prediction type, eta)
SCHEDULERS = {
    "ddim-edge": (edge_scheduler, "sample", 1.0),
    "ddim-linear": (lambda: DDIMScheduler(prediction_type="epsilon"), "epsilon", 1.0),
    "ddpm": (lambda: DDPMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="epsilon"), "epsilon", 0.0),
    "dpm++": (lambda: DPMSolverMultistepScheduler(prediction_type="v_prediction"), "v_prediction", 0.0),
    "sde-dpm++": (lambda: DPMSolverMultistepScheduler(algorithm_type="sde-dpmsolver++"), "epsilon", 0.0),
    "flow": (lambda: FlowMatchEulerDiscreteScheduler(shift=2.0), "flow", 0.0),
}
METHODS = {
    "mdpa": lambda: ControlEnergyGuidance(),
    "mdpa-adam": lambda: ControlEnergyGuidance(solver="adam"),
    **{name: (lambda name=name: ScheduleGuidance(name)) for name in ("linear", "sigmoid", "sine", "cosine")},
}


def toy(sched, ptype):
    tables = {} if ptype == "flow" else {"alphas_cumprod": sched.alphas_cumprod}
    return GaussianClassModel(MEANS, L, prediction_type=ptype, **tables)


def step_kwargs(sched, eta, noise):
    if isinstance(sched, DDIMScheduler):
        return {"eta": eta, "variance_noise": noise} if eta > 0 else {"eta": eta}
    if isinstance(sched, DPMSolverMultistepScheduler) and sched.config.algorithm_type.startswith("sde"):
        return {"variance_noise": noise}
    return {"generator": torch.Generator().manual_seed(1)} if isinstance(sched, DDPMScheduler) else {}


def plain_loop(name, steps, seed=0):
    """One state stepped by hand with `guarded_step` (the output a smooth function of the state): the final state."""
    make, _, eta = SCHEDULERS[name]
    sched = make()
    sched.set_timesteps(steps)
    g = torch.Generator().manual_seed(seed)
    x = torch.randn((1, 4), generator=g) * getattr(sched, "init_noise_sigma", 1.0)
    for i, t in enumerate(sched.timesteps):  # a NaN or inf of any step carries to the end
        kwargs = step_kwargs(sched, eta, torch.randn(x.shape, generator=g))
        x = guarded_step(sched, torch.tanh(x), t, x, step=i, check=False, **kwargs).prev_sample
    return x


def guarded_counts(name):
    """The step counts 1..200 where the DDIM guard acts, with the timesteps it acts at."""
    make, _, eta = SCHEDULERS[name]
    sched, counts = make(), {}
    for steps in range(1, 201):
        sched.set_timesteps(steps)
        where = [int(t) for t in sched.timesteps if ddim_direction_term(sched, t, eta)[0] < 0]
        if where:
            counts[steps] = where
    return counts


# The four kinds of supported scheduler by default; DDIM with linear betas and SDE-DPM-Solver++ with the slow tests.
@pytest.mark.parametrize("name", ["ddim-edge", "ddpm", "dpm++", "flow",
                                  pytest.param("ddim-linear", marks=pytest.mark.slow),
                                  pytest.param("sde-dpm++", marks=pytest.mark.slow)])
def test_every_step_count_from_1_to_200_is_finite(name, one_thread):
    for steps in range(1, 201):
        assert torch.isfinite(plain_loop(name, steps)).all(), (name, steps)


def test_the_guard_acts_only_where_diffusers_rounds_below_zero():
    assert guarded_counts("ddim-edge") == {5: [999]}  # the float32 rounding of the 999 -> 799 step
    assert guarded_counts("ddim-linear") == {}


def test_five_edge_steps_were_nan_in_diffusers_and_are_finite_here():
    sched = edge_scheduler()
    sched.set_timesteps(5)
    t = sched.timesteps[0]
    term, alpha_prev, std = ddim_direction_term(sched, t, 1.0)
    assert term < 0 and term > -1e-6  # a rounding error of the exact (1 - a_prev)^2 a_t / (a_prev (1 - a_t)) >= 0
    g = torch.Generator().manual_seed(0)
    x, out, noise = (torch.randn((2, L, D), generator=g) for _ in range(3))
    kwargs = dict(eta=1.0, use_clipped_model_output=True, variance_noise=noise)
    assert torch.isnan(sched.step(out, t, x, **kwargs).prev_sample).all()
    guarded = guarded_step(sched, out, t, x, **kwargs)
    x0 = out.clamp(-1, 1)  # EDGE's scheduler clips x0
    assert torch.equal(guarded.prev_sample, alpha_prev**0.5 * x0 + std * noise)
    assert torch.equal(guarded.pred_original_sample, x0)


def test_the_guarded_step_draws_the_noise_diffusers_would_from_a_generator():
    sched = edge_scheduler()
    sched.set_timesteps(5)
    t = sched.timesteps[0]
    x, out = torch.randn((2, 1, L, D), generator=torch.Generator().manual_seed(0)).unbind(0)
    drawn = guarded_step(sched, out, t, x, eta=1.0, generator=torch.Generator().manual_seed(3)).prev_sample
    noise = torch.randn(out.shape, generator=torch.Generator().manual_seed(3))
    assert torch.equal(drawn, guarded_step(sched, out, t, x, eta=1.0, variance_noise=noise).prev_sample)


@pytest.mark.parametrize("name", SCHEDULERS)
def test_every_other_step_is_diffusers_bit_for_bit(name):
    make, ptype, eta = SCHEDULERS[name]
    for steps in (1, 5, 10, 50, 200):
        ours, theirs = make(), make()
        ours.set_timesteps(steps)
        theirs.set_timesteps(steps)
        g = torch.Generator().manual_seed(steps)
        x = torch.randn((1, L, D), generator=g)
        for t in ours.timesteps:
            out, noise = torch.randn(x.shape, generator=g), torch.randn(x.shape, generator=g)
            kwargs = step_kwargs(ours, eta, noise)
            if isinstance(ours, DDIMScheduler) and ddim_direction_term(ours, t, eta)[0] < 0:
                continue  # the guarded step (the test above)
            a = guarded_step(ours, out, t, x, **kwargs).prev_sample
            b = theirs.step(out, t, x, **step_kwargs(theirs, eta, noise)).prev_sample
            assert torch.equal(a, b), (name, steps, int(t))
            x = a


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", ["ddim-edge", "ddpm", "dpm++", "flow"])
def test_every_method_samples_finite_at_the_guarded_and_the_fewest_step_counts(name, method, one_thread):
    make, ptype, eta = SCHEDULERS[name]
    sched = make()
    sampler = LongRangeSampler(toy(sched, ptype), sched, prediction_type=ptype, segment_length=L, overlap=2)
    for steps in (1, 2, 5):
        result = sampler.sample(torch.tensor(0), torch.tensor(1), torch.tensor(NULL_CLASS), num_segments=3,
                                feature_dim=D, guidance=METHODS[method](), num_inference_steps=steps, eta=eta,
                                progress=False, generator=torch.Generator().manual_seed(0))
        assert torch.isfinite(result.segments).all() and torch.isfinite(result.weights).all(), steps


def test_a_step_that_makes_nan_is_named_as_the_schedulers():
    class Broken(DDIMScheduler):
        def step(self, model_output, timestep, sample, **kwargs):
            out = super().step(model_output, timestep, sample, **kwargs)
            out.prev_sample = out.prev_sample / 0 * 0  # NaN from finite inputs
            return out

    sched = Broken(prediction_type="sample", clip_sample=False)
    sampler = LongRangeSampler(toy(sched, "sample"), sched, segment_length=L, overlap=2)
    with pytest.raises(NonFiniteStep, match=r"Broken.step returned NaN or inf in `prev_sample` at step 0 "
                                             r"\(timestep 900\).*not the model"):
        sampler.sample(torch.tensor(0), torch.tensor(1), torch.tensor(NULL_CLASS), num_segments=2, feature_dim=D,
                       num_inference_steps=10, progress=False)


def test_a_model_that_makes_nan_is_named_as_the_models(ddim):
    def nan_model(x, t, cond):
        return torch.full_like(x, float("nan"))

    sampler = LongRangeSampler(nan_model, ddim, segment_length=L, overlap=2)
    with pytest.raises(ValueError, match=r"model_fn returned NaN or inf at step 0 .*the model's output"):
        sampler.sample(torch.tensor(0), torch.tensor(1), torch.tensor(NULL_CLASS), num_segments=2, feature_dim=D,
                       num_inference_steps=3, progress=False)


def test_on_an_accelerator_the_first_place_is_named_at_the_end():
    from dpa_guidance.sampling import _FiniteCheck

    timesteps = torch.tensor([900, 500, 100])
    check = _FiniteCheck(torch.device("meta"))  # any non-CPU device: verdicts wait for the end of the run
    ok, bad = torch.ones(2, 3), torch.full((2, 3), float("nan"))
    check.check(ok, 0, timesteps[0])
    check.check_step(edge_scheduler(), ok, ok, ok, 0, timesteps[0])
    check.check(ok, 1, timesteps[1])
    check.check_step(edge_scheduler(), ok, ok, bad, 1, timesteps[1])  # the step's, not the model's
    check.check(bad, 2, timesteps[2])
    with pytest.raises(NonFiniteStep, match=r"DDIMScheduler.step returned NaN or inf .* at step 1 \(timestep 500\)"):
        check.finish(timesteps)
