"""The guiders driven the way diffusers drives guiders, every supported scheduler, any segment shape."""

import functools
import inspect
import json
import runpy
from pathlib import Path

import pytest
import torch
from diffusers import (
    DDIMScheduler,
    DDPMScheduler,
    DPMSolverMultistepScheduler,
    EulerDiscreteScheduler,
    FlowMatchEulerDiscreteScheduler,
)
from diffusers.guiders.guider_utils import BaseGuidance
from diffusers.modular_pipelines.modular_pipeline import BlockState

from dpa_guidance import ControlEnergyGuidance, LongRangeSampler, ScheduleGuidance
from dpa_guidance.conversions import SUPPORTED_SCHEDULERS, scheduler_levels
from dpa_guidance.energy import stitch_overlaps
from dpa_guidance.guidance import TESTED_DIFFUSERS, check_guider_api
from dpa_guidance.testing import NULL_CLASS, GaussianClassModel

L, OV, D, K, B, STEPS = 10, 3, 2, 3, 2, 6
SRC, TGT, NULL = torch.tensor(0), torch.tensor(1), torch.tensor(NULL_CLASS)
MEANS = torch.tensor([[-1.0, 0.5], [1.0, -0.5]])
F64 = torch.float64

# name: (scheduler factory, the model's prediction type, eta)
SCHEDULERS = {
    "ddim-eta0": (lambda: DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="sample",
                                        clip_sample=False), "sample", 0.0),
    "ddim-eta1": (lambda: DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="epsilon",
                                        clip_sample=False), "epsilon", 1.0),
    "ddpm": (lambda: DDPMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="epsilon",
                                   clip_sample=False), "epsilon", 0.0),
    "dpm++": (lambda: DPMSolverMultistepScheduler(prediction_type="v_prediction"), "v_prediction", 0.0),
    "sde-dpm++": (lambda: DPMSolverMultistepScheduler(algorithm_type="sde-dpmsolver++"), "epsilon", 0.0),
    "dpm++-flow": (lambda: DPMSolverMultistepScheduler(prediction_type="flow_prediction", use_flow_sigmas=True,
                                                      flow_shift=2.0), "flow", 0.0),
    "flow": (lambda: FlowMatchEulerDiscreteScheduler(shift=2.0), "flow", 0.0),
}
DETERMINISTIC = ("ddim-eta0", "dpm++", "dpm++-flow", "flow")


def model_for(sched, ptype, means=MEANS, length=L):
    tables = {} if ptype == "flow" else {"alphas_cumprod": sched.alphas_cumprod}
    return GaussianClassModel(means, length, prediction_type=ptype, **tables)


def on_segments(model, x, t, cond):
    """Call a (N, L, *F) model on segments (B, K, L, *F) with one condition for all of them."""
    n = x.shape[0] * x.shape[1]
    return model(x.flatten(0, 1), t.expand(n), cond.expand(n)).reshape(x.shape)


def step_kwargs(sched, eta, noise, generator):
    """What a hand loop passes to ``step``: stitched noise where the scheduler takes it, else the generator."""
    params = inspect.signature(sched.step).parameters
    kwargs = {"eta": eta} if "eta" in params else {}
    if noise is not None:
        kwargs["variance_noise"] = noise
    elif "generator" in params:
        kwargs["generator"] = generator
    return kwargs


def takes_noise(sched, eta):
    if isinstance(sched, DDIMScheduler):
        return eta > 0
    return isinstance(sched, DPMSolverMultistepScheduler) and sched.config.algorithm_type.startswith("sde")


def initial_noise(sched, generator):
    """The sampler's first draw: (B, K, L, D) noise scaled by the scheduler's initial sigma (flow: 1)."""
    return torch.randn((B, K, L, D), generator=generator, dtype=F64) * getattr(sched, "init_noise_sigma", 1.0)


def guider_loop(guider, model, sched, ptype, eta, seed, source=SRC, target=TGT, overlap=OV):
    """A diffusers-style hand loop: set_state, prepare_inputs, one model call per batch, guider(batches)."""
    g = torch.Generator().manual_seed(seed)
    guider.set_scheduler(sched, prediction_type=ptype, eta=eta)
    guider.set_layout(num_segments=K, segment_length=L, overlap=overlap)
    sched.set_timesteps(STEPS)
    x = guider.stitch(initial_noise(sched, g))
    for i, t in enumerate(sched.timesteps):
        guider.set_state(i, STEPS, t, latents=x)
        batches = guider.prepare_inputs({"class_labels": (source, target, NULL)})
        for batch in batches:
            guider.prepare_models(model)
            batch.noise_pred = on_segments(model, x, t, batch.class_labels)
            guider.cleanup_models(model)
        pred = guider(batches).pred
        noise = guider.stitch(torch.randn(x.shape, generator=g, dtype=F64)) if takes_noise(sched, eta) else None
        x = guider.stitch(sched.step(pred, t, x, **step_kwargs(sched, eta, noise, g)).prev_sample)
    return x


def sampler_run(name, guidance, seed=0, source=SRC, target=TGT, overlap=OV, feature_dim=D):
    make, ptype, eta = SCHEDULERS[name]
    sched = make()
    sampler = LongRangeSampler(model_for(sched, ptype), sched, prediction_type=ptype, segment_length=L,
                               overlap=overlap)
    return sampler.sample(source, target, NULL, num_segments=K, batch_size=B, feature_dim=feature_dim,
                          guidance=guidance, num_inference_steps=STEPS, eta=eta, progress=False,
                          generator=torch.Generator().manual_seed(seed), dtype=F64)


# ---------------------------------------------------------------------------------- guider API
def test_guider_api_is_checked():
    check_guider_api()

    class NoBatch:
        _identifier_key = "id"

        def set_state(self, step, num_inference_steps, timestep):
            pass

    with pytest.raises(ImportError, match=r"_prepare_batch. is missing.*") as info:
        check_guider_api(NoBatch)
    assert TESTED_DIFFUSERS in str(info.value)

    class Renamed(BaseGuidance):
        def set_state(self, step, total_steps, t):
            pass

    with pytest.raises(ImportError, match="set_state"):
        check_guider_api(Renamed)


def test_run_state_stays_out_of_the_config(tmp_path):
    make, ptype, eta = SCHEDULERS["ddim-eta0"]
    g = ControlEnergyGuidance(lam=2.0)
    g.set_scheduler(make(), prediction_type=ptype)
    g.set_layout(K, L, OV, root_channels=(0,))
    g.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "guider_config.json").read_text())
    assert saved["lam"] == 2.0 and not {"layout", "scheduler", "latents", "history"} & set(saved)
    loaded = ControlEnergyGuidance.from_pretrained(tmp_path)
    assert loaded.get_state()["layout"] is None and g.get_state()["layout"].root_channels == (0,)
    assert "prediction_type" in repr(g) and g.new().get_state()["prediction_type"] is None


def test_prepare_inputs_gives_one_block_state_per_prediction():
    g = ControlEnergyGuidance()
    emb = torch.randn(3, 4)
    batches = g.prepare_inputs({"class_labels": (SRC, TGT, NULL), "shared": emb})
    assert [b.__guidance_identifier__ for b in batches] == ["pred_cond_source", "pred_cond_target", "pred_uncond"]
    assert [int(b.class_labels) for b in batches] == [0, 1, NULL_CLASS]
    assert all(b.shared is emb for b in batches)
    state = BlockState(src=SRC, tgt=TGT, null=NULL)
    from_state = g.prepare_inputs_from_block_state(state, {"class_labels": ("src", "tgt", "null")})
    assert [int(b.class_labels) for b in from_state] == [0, 1, NULL_CLASS]
    with pytest.raises(ValueError, match="triple"):
        g.prepare_inputs({"class_labels": (SRC, NULL)})  # what diffusers' stock CFG blocks pass


@pytest.mark.parametrize("name", list(SCHEDULERS))
@pytest.mark.parametrize("guidance", [ControlEnergyGuidance(), ScheduleGuidance("sine")], ids=["energy", "sine"])
def test_guider_hand_loop_equals_the_sampler(name, guidance):
    result = sampler_run(name, guidance)
    make, ptype, eta = SCHEDULERS[name]
    sched = make()
    guider = guidance.new()
    x = guider_loop(guider, model_for(sched, ptype), sched, ptype, eta, seed=0)
    torch.testing.assert_close(x, result.segments, rtol=0, atol=1e-10)
    records = guider.records()
    for key in ("weights", "energy", "overlap_cost", "objective", "energy_scale"):
        torch.testing.assert_close(records[key], getattr(result, key), rtol=1e-8, atol=1e-10)
    assert torch.equal(records["timesteps"], result.timesteps)


# -------------------------------------------------------------------------------- schedulers
@pytest.mark.parametrize("name", list(SCHEDULERS))
@pytest.mark.parametrize("weighting", ["ddim", "kl"])
def test_every_scheduler_runs_a_transition_with_identical_overlaps(name, weighting):
    result = sampler_run(name, ControlEnergyGuidance(energy_weighting=weighting))
    seg = result.segments
    assert torch.isfinite(seg).all() and torch.isfinite(result.objective).all()
    for k in range(K - 1):
        assert torch.equal(seg[:, k + 1, :OV], seg[:, k, L - OV:])
    assert (result.weights[:, :, 0] == 0).all() and (result.weights[:, :, -1] == 1).all()
    # the transition reaches the target: the last segment sits nearer class 1 than class 0
    last = seg[:, -1].mean(dim=(0, 1))
    assert (last - MEANS[1].double()).norm() < (last - MEANS[0].double()).norm()


@pytest.mark.parametrize("weighting", ["none", "ddim", "kl"])
def test_flow_first_step_at_sigma_one_has_a_finite_energy_weight(weighting):
    sched = FlowMatchEulerDiscreteScheduler()
    sched.set_timesteps(STEPS)
    levels = scheduler_levels(sched, 0)
    assert levels.level.alpha.item() == 0.0  # x_t is pure noise: the eps-space control vanishes
    c_t = ControlEnergyGuidance(energy_weighting=weighting).energy_scale(levels.level, levels.level_next)
    assert c_t.item() == (1.0 if weighting == "none" else 0.0)  # "none" is c_t = 1 by definition


def plain_loop(name, seed, overlap):
    """Conditional sampling of every segment with the source class, no mixing; stitching only if overlap > 0."""
    make, ptype, eta = SCHEDULERS[name]
    sched = make()
    model = model_for(sched, ptype)
    g = torch.Generator().manual_seed(seed)
    sched.set_timesteps(STEPS)
    x = stitch_overlaps(initial_noise(sched, g), overlap)
    for t in sched.timesteps:
        pred = stitch_overlaps(on_segments(model, x, t, SRC), overlap)
        noise = None
        if takes_noise(sched, eta):
            noise = stitch_overlaps(torch.randn(x.shape, generator=g, dtype=F64), overlap)
        x = stitch_overlaps(sched.step(pred, t, x, **step_kwargs(sched, eta, noise, g)).prev_sample, overlap)
    return x


@pytest.mark.parametrize("name", DETERMINISTIC)
def test_the_batched_plain_loop_is_sampling_each_segment_alone(name):
    make, ptype, _ = SCHEDULERS[name]
    x = initial_noise(make(), torch.Generator().manual_seed(3))
    batched = plain_loop(name, seed=3, overlap=0)
    for k in range(K):
        sched = make()  # a fresh scheduler per segment: DPM-Solver keeps per-run history
        model = model_for(sched, ptype)
        sched.set_timesteps(STEPS)
        xk = x[:, k]
        for t in sched.timesteps:
            xk = sched.step(model(xk, t.expand(B), SRC.expand(B)), t, xk).prev_sample
        torch.testing.assert_close(xk, batched[:, k], rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", list(SCHEDULERS))
@pytest.mark.parametrize("overlap", [0, OV])
def test_target_equal_to_source_at_scale_one_is_plain_sampling(name, overlap):
    result = sampler_run(name, ControlEnergyGuidance(guidance_scale=1.0, stitching="copy"), seed=3, target=SRC,
                         overlap=overlap)  # the plain loop copies
    torch.testing.assert_close(result.segments, plain_loop(name, seed=3, overlap=overlap), rtol=0, atol=1e-9)


def test_dpm_solver_steps_once_per_denoising_step():
    make, ptype, _ = SCHEDULERS["dpm++"]
    sched = make()
    calls = []
    step = sched.step

    @functools.wraps(step)
    def counted(model_output, timestep, sample, **kwargs):
        calls.append(tuple(sample.shape))
        return step(model_output, timestep, sample, **kwargs)

    sched.step = counted
    LongRangeSampler(model_for(sched, ptype), sched, segment_length=L, overlap=OV).sample(
        SRC, TGT, NULL, num_segments=K, batch_size=B, feature_dim=D, num_inference_steps=STEPS, progress=False)
    assert calls == [(B, K, L, D)] * STEPS  # one call over all segments: its history stays consistent


# -------------------------------------------------------------------------------------- errors
def test_unsupported_schedulers_are_named_with_the_supported_list():
    with pytest.raises(TypeError, match="EulerDiscreteScheduler is not supported") as info:
        LongRangeSampler(lambda x, t, c: x, EulerDiscreteScheduler(), segment_length=L, overlap=OV)
    for cls in SUPPORTED_SCHEDULERS:
        assert cls.__name__ in str(info.value)
    with pytest.raises(TypeError, match="EulerDiscreteScheduler"):
        ControlEnergyGuidance().set_scheduler(EulerDiscreteScheduler())


@pytest.mark.parametrize("sched, declared", [
    (DPMSolverMultistepScheduler(prediction_type="epsilon"), "sample"),
    (DPMSolverMultistepScheduler(prediction_type="flow_prediction", use_flow_sigmas=True), "epsilon"),
    (FlowMatchEulerDiscreteScheduler(), "v_prediction"),
    (DDIMScheduler(prediction_type="epsilon"), "flow"),
    (DDPMScheduler(prediction_type="v_prediction"), "epsilon"),
])
def test_prediction_type_mismatches_are_refused(sched, declared):
    with pytest.raises(ValueError, match="disagrees"):
        LongRangeSampler(lambda x, t, c: x, sched, prediction_type=declared, segment_length=L, overlap=OV)
    with pytest.raises(ValueError, match="disagrees"):
        ControlEnergyGuidance().set_scheduler(sched, prediction_type=declared)


def test_flow_defaults_and_dpm_flow_needs_flow_sigmas():
    assert LongRangeSampler(lambda x, t, c: x, FlowMatchEulerDiscreteScheduler(), segment_length=L,
                            overlap=OV).prediction_type == "flow"
    with pytest.raises(ValueError, match="use_flow_sigmas"):
        LongRangeSampler(lambda x, t, c: x, DPMSolverMultistepScheduler(prediction_type="flow_prediction"),
                         segment_length=L, overlap=OV)


def test_guider_refuses_a_loop_it_cannot_follow():
    make, ptype, _ = SCHEDULERS["ddim-eta0"]
    sched = make()
    sched.set_timesteps(STEPS)
    x = torch.zeros(B, K, L, D)
    g = ControlEnergyGuidance()
    g.set_state(0, STEPS, sched.timesteps[0], latents=x)
    with pytest.raises(ValueError, match="set_scheduler"):
        g.forward(x, x, x)
    g.set_scheduler(sched)
    with pytest.raises(ValueError, match="set_layout"):
        g.forward(x, x, x)
    g.set_layout(K, L, OV)
    g.set_state(0, STEPS, sched.timesteps[1], latents=x)
    with pytest.raises(ValueError, match="does not match the scheduler's timesteps"):
        g.forward(x, x, x)
    g.set_state(0, STEPS, sched.timesteps[0], latents=x[:, :2])
    with pytest.raises(ValueError, match="latents"):
        g.forward(x, x, x)
    g.set_state(0, STEPS, sched.timesteps[0], latents=x)
    with pytest.raises(ValueError, match="pred_uncond"):
        g.forward(x, x, x[..., :1])
    with pytest.raises(ValueError, match="overlap"):
        g.set_layout(K, L, L)
    with pytest.raises(ValueError, match="eta"):
        g.set_scheduler(sched, eta=-1.0)


def test_disabled_guider_keeps_the_initial_weights():
    make, ptype, eta = SCHEDULERS["ddim-eta0"]
    sched = make()
    guider = ControlEnergyGuidance(trust_region=None)
    guider.disable()
    guider_loop(guider, model_for(sched, ptype), sched, ptype, eta, seed=0)
    weights = guider.records()["weights"]
    assert torch.equal(weights, torch.linspace(0, 1, K, dtype=F64).expand_as(weights))
    assert all(not d["optimised"] for d in guider.records()["diagnostics"])


# ------------------------------------------------------------------------------ segment shapes
class ImageModel:
    """An analytic denoiser of (N, C, H, W) images whose columns are frames of a GaussianClassModel."""

    def __init__(self, sched, channels, height):
        means = torch.tensor([[-1.0], [1.0]]).expand(2, channels * height)
        self.c, self.h = channels, height
        self.columns = model_for(sched, "sample", means=means)

    def __call__(self, image, t, cond):
        n, c, h, w = image.shape
        frames = image.permute(0, 3, 1, 2).reshape(n, w, c * h)
        return self.columns(frames, t, cond).reshape(n, w, c, h).permute(0, 2, 3, 1)


def test_panorama_through_a_model_fn_that_moves_the_width():
    make, _, _ = SCHEDULERS["ddim-eta0"]
    sched = make()
    image_model = ImageModel(sched, channels=2, height=3)

    def model_fn(x, t, cond):  # x (N, W, C, H): width is the sequence axis
        return image_model(x.movedim(1, -1), t, cond).movedim(-1, 1)

    sampler = LongRangeSampler(model_fn, sched, segment_length=L, overlap=OV)
    result = sampler.sample(SRC, TGT, NULL, num_segments=4, batch_size=B, feature_dim=(2, 3),
                            num_inference_steps=STEPS, progress=False, generator=torch.Generator().manual_seed(0))
    panorama = result.sequence.movedim(1, -1)  # (B, C, H, W)
    assert panorama.shape == (B, 2, 3, L + 3 * (L - OV))
    for k in range(3):
        assert torch.equal(result.segments[:, k + 1, :OV], result.segments[:, k, L - OV:])
    left, right = panorama[..., :L].mean(), panorama[..., -L:].mean()
    assert left < -0.5 and right > 0.5  # left is class 0 (mean -1), right class 1 (mean +1)


def test_feature_dim_int_and_tuple_agree():
    a = sampler_run("ddim-eta0", ScheduleGuidance("linear"), feature_dim=D)
    b = sampler_run("ddim-eta0", ScheduleGuidance("linear"), feature_dim=(D,))
    assert torch.equal(a.segments, b.segments)


def test_example_runs():
    path = Path(__file__).resolve().parents[1] / "examples" / "diffusers_guider.py"
    runpy.run_path(str(path), run_name="__main__")

