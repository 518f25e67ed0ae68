"""CFG++ as the mixing rule: x0 from the mixed prediction, re-noising with the unconditional eps."""

import pytest
import torch
from conftest import gaussian_model
from diffusers import DDIMScheduler, DDPMScheduler, DPMSolverMultistepScheduler, FlowMatchEulerDiscreteScheduler

from dpa_guidance import ControlEnergyGuidance, LongRangeSampler, ScheduleGuidance
from dpa_guidance.energy import stitch_overlaps
from dpa_guidance.testing import NULL_CLASS

L, OV, D, K, B, STEPS = 10, 3, 3, 3, 2, 6
SRC, TGT, NULL = torch.tensor(0), torch.tensor(1), torch.tensor(NULL_CLASS)
PTYPES = ("epsilon", "sample", "v_prediction")
SCHEDULERS = {"ddim-eta0": (DDIMScheduler, 0.0), "ddim-eta1": (DDIMScheduler, 1.0), "ddpm": (DDPMScheduler, 0.0)}


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    pass


def make(name, ptype="sample"):
    cls, eta = SCHEDULERS[name]
    return cls(beta_schedule="squaredcos_cap_v2", prediction_type=ptype, clip_sample=False), eta


def run(name, guidance, ptype="sample", source=SRC, target=TGT, seed=0, dtype=torch.float32):
    sched, eta = make(name, ptype)
    sampler = LongRangeSampler(gaussian_model(sched, L, D, ptype), sched, segment_length=L, overlap=OV)
    return sampler.sample(source, target, NULL, num_segments=K, batch_size=B, feature_dim=D, guidance=guidance,
                          num_inference_steps=STEPS, eta=eta, generator=torch.Generator().manual_seed(seed),
                          progress=False, dtype=dtype)


def on_segments(model, x, t, cond):
    n = x.shape[0] * x.shape[1]
    return model(x.flatten(0, 1), t.expand(n), cond.expand(n)).reshape(x.shape)


def x0_and_eps(pred, x, ptype, a, g):
    """The x0 and eps estimates of a native prediction at x_t = a x0 + g eps."""
    if ptype == "epsilon":
        return (x - g * pred) / a, pred
    if ptype == "sample":
        return pred, (x - a * pred) / g
    return a * x - g * pred, a * pred + g * x  # v = a eps - g x0


def next_alpha_bar(sched, i):
    """abar' of step i as DDIM (t - T/N, else final) and DDPM (next timestep, else 1) define it."""
    ts, table = sched.timesteps, sched.alphas_cumprod.double()
    if isinstance(sched, DDIMScheduler):
        prev = int(ts[i]) - sched.config.num_train_timesteps // sched.num_inference_steps
        return table[prev] if prev >= 0 else torch.tensor(float(sched.final_alpha_cumprod), dtype=torch.float64)
    return table[int(ts[i + 1])] if i + 1 < len(ts) else torch.tensor(1.0, dtype=torch.float64)


def hand_cfgpp(name, ptype, seed, s=2.0):
    """x_{t-1} = sqrt(abar') x0(P) + sqrt(1 - abar' - sigma^2) eps(U) + sigma z, one formula for DDIM and DDPM."""
    sched, eta = make(name, ptype)
    model = gaussian_model(sched, L, D, ptype)
    g = torch.Generator().manual_seed(seed)
    w = torch.linspace(0, 1, K, dtype=torch.float64).reshape(1, K, 1, 1)
    x = stitch_overlaps(torch.randn((B, K, L, D), generator=g, dtype=torch.float64), OV)
    sched.set_timesteps(STEPS)
    for i, t in enumerate(sched.timesteps):
        abar, abar_next = sched.alphas_cumprod.double()[t], next_alpha_bar(sched, i)
        U, A, T = (on_segments(model, x, t, c) for c in (NULL, SRC, TGT))
        P = stitch_overlaps(U + s * ((1 - w) * (A - U) + w * (T - U)), OV)
        x0, _ = x0_and_eps(P, x, ptype, abar.sqrt(), (1 - abar).sqrt())
        _, eps = x0_and_eps(stitch_overlaps(U, OV), x, ptype, abar.sqrt(), (1 - abar).sqrt())
        variance = (1 - abar_next) / (1 - abar) * (1 - abar / abar_next)  # DDPM's posterior variance
        std = eta * variance.sqrt() if isinstance(sched, DDIMScheduler) else variance.clamp_min(1e-20).sqrt()
        x = abar_next.sqrt() * x0 + (1 - abar_next - std**2).clamp_min(0).sqrt() * eps
        if isinstance(sched, DDIMScheduler) and eta > 0:
            x = x + std * stitch_overlaps(torch.randn(x.shape, generator=g, dtype=x.dtype), OV)
        elif isinstance(sched, DDPMScheduler) and t > 0:
            x = x + std * torch.randn(x.shape, generator=g, dtype=x.dtype)  # DDPM draws from the generator
        x = stitch_overlaps(x, OV)
    return x


@pytest.mark.parametrize("ptype", PTYPES)
@pytest.mark.parametrize("name", list(SCHEDULERS))
def test_cfgpp_equals_a_hand_written_loop(name, ptype):
    result = run(name, ScheduleGuidance("linear", mixing="cfg++", stitching="copy"), ptype, dtype=torch.float64)
    torch.testing.assert_close(result.segments, hand_cfgpp(name, ptype, seed=0), rtol=0, atol=1e-6)


@pytest.mark.parametrize("ptype", PTYPES)
@pytest.mark.parametrize("name", list(SCHEDULERS))
def test_cfgpp_differs_from_cfg_and_keeps_the_overlaps(name, ptype):
    cfgpp = run(name, ControlEnergyGuidance(mixing="cfg++"), ptype)
    cfg = run(name, ControlEnergyGuidance(), ptype)
    seg = cfgpp.segments
    assert torch.isfinite(seg).all() and torch.isfinite(cfgpp.objective).all()
    assert (seg - cfg.segments).abs().max() > 1e-2
    for k in range(K - 1):
        assert torch.equal(seg[:, k + 1, :OV], seg[:, k, L - OV:])
    assert (cfgpp.weights[..., 0] == 0).all() and (cfgpp.weights[..., -1] == 1).all()


@pytest.mark.parametrize("ptype", PTYPES)
@pytest.mark.parametrize("name", list(SCHEDULERS))
@pytest.mark.parametrize("scale, source, target", [(1.0, NULL, NULL), (0.0, SRC, TGT)], ids=["null", "scale0"])
def test_cfgpp_is_ordinary_sampling_when_the_mix_is_unconditional(name, ptype, scale, source, target):
    """P == U (scale 1 with source = target = null, or scale 0): CFG++ and CFG both sample unconditionally."""
    cfgpp = run(name, ScheduleGuidance("linear", guidance_scale=scale, mixing="cfg++"), ptype, source, target)
    cfg = run(name, ScheduleGuidance("linear", guidance_scale=scale), ptype, source, target)
    torch.testing.assert_close(cfgpp.segments, cfg.segments, rtol=0, atol=1e-5)


def test_guider_loop_with_cfgpp_equals_the_sampler():
    result = run("ddim-eta1", ControlEnergyGuidance(mixing="cfg++"), "epsilon", dtype=torch.float64)
    sched, eta = make("ddim-eta1", "epsilon")
    model = gaussian_model(sched, L, D, "epsilon")
    guider = ControlEnergyGuidance(mixing="cfg++")
    guider.set_scheduler(sched, eta=eta)
    guider.set_layout(K, L, OV)
    g = torch.Generator().manual_seed(0)
    sched.set_timesteps(STEPS)
    x = guider.stitch(torch.randn((B, K, L, D), generator=g, dtype=torch.float64))
    for i, t in enumerate(sched.timesteps):
        guider.set_state(i, STEPS, t, latents=x)
        batches = guider.prepare_inputs({"class_labels": (SRC, TGT, NULL)})
        for batch in batches:
            batch.noise_pred = on_segments(model, x, t, batch.class_labels)
        out = guider(batches)
        noise = guider.stitch(torch.randn(x.shape, generator=g, dtype=x.dtype))
        x = guider.stitch(sched.step(out.pred, t, out.sample, eta=eta, variance_noise=noise).prev_sample)
    torch.testing.assert_close(x, result.segments, rtol=0, atol=1e-10)


@pytest.mark.parametrize("sched", [DPMSolverMultistepScheduler(), FlowMatchEulerDiscreteScheduler()],
                         ids=["dpm++", "flow"])
def test_unsupported_schedulers_are_refused(sched):
    name = type(sched).__name__
    sampler = LongRangeSampler(lambda x, t, c: x, sched, segment_length=L, overlap=OV)
    for guidance in (ControlEnergyGuidance(mixing="cfg++"), ScheduleGuidance(mixing="cfg++")):
        with pytest.raises(ValueError, match=f"does not support {name}; use one of DDIMScheduler, DDPMScheduler"):
            sampler.sample(SRC, TGT, NULL, num_segments=K, guidance=guidance, num_inference_steps=2, progress=False)
        with pytest.raises(ValueError, match=name):
            guidance.set_scheduler(sched)


def test_mixing_is_saved_and_checked(tmp_path):
    for cls in (ControlEnergyGuidance, ScheduleGuidance):
        assert cls().config.mixing == "cfg"
        cls(mixing="cfg++").save_pretrained(tmp_path / cls.__name__)
        assert cls.from_pretrained(tmp_path / cls.__name__).config.mixing == "cfg++"
        with pytest.raises(ValueError, match=r"`mixing` must be one of \('cfg', 'cfg\+\+'\), got 'cfgpp'"):
            cls(mixing="cfgpp")
