"""A new user's own model in the sampler: output objects, per-sample conditions, feature_dim, condition types,
prediction-type advice and the two denoiser contracts."""

import runpy
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from conftest import gaussian_model
from diffusers import (
    DDIMScheduler,
    DDPMScheduler,
    DPMSolverMultistepScheduler,
    FlowMatchEulerDiscreteScheduler,
    UNet2DModel,
)
from diffusers.models.unets.unet_2d import UNet2DOutput

import dpa_guidance.guidance
from dpa_guidance import ControlEnergyGuidance, LongRangeSampler, ScheduleGuidance
from dpa_guidance.testing import NULL_CLASS, GaussianClassModel
from dpa_guidance.timeline import as_condition, segment_conditions, window_conditions

pytestmark = pytest.mark.usefixtures("one_thread")

L, OV, D, K = 8, 4, 3, 3
SRC, TGT, NULL = torch.tensor(0), torch.tensor(1), torch.tensor(NULL_CLASS)
F64 = torch.float64
SIZES = {"segment_length": L, "overlap": OV}
SCHEDULERS = {  # name: (factory, the model's prediction type)
    "ddim": (lambda: DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="epsilon", clip_sample=False),
             "epsilon"),
    "dpm++": (lambda: DPMSolverMultistepScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="epsilon"),
              "epsilon"),
    "flow": (lambda: FlowMatchEulerDiscreteScheduler(), "flow"),
}


def toy_for(sched, ptype):
    if ptype == "flow":  # flow time sigma = t / 1000, no alpha_bar table
        return GaussianClassModel(gaussian_model(DDIMScheduler(), L, D).means, L, prediction_type="flow")
    return gaussian_model(sched, L, D, prediction_type=ptype)


def draw(sampler, steps=3, seed=0, **kwargs):
    kwargs = {"source": SRC, "target": TGT, "null": NULL, "num_segments": K, "feature_dim": D, **kwargs}
    return sampler.sample(num_inference_steps=steps, generator=torch.Generator().manual_seed(seed), progress=False,
                          dtype=F64, **kwargs)


def ddim_sampler(model_fn=None, **kwargs):
    sched = SCHEDULERS["ddim"][0]()
    model_fn = toy_for(sched, "epsilon") if model_fn is None else model_fn
    return LongRangeSampler(model_fn, sched, segment_length=L, overlap=OV, **kwargs)


class Recorder:
    """Wraps a model_fn and keeps the conditions of every call."""

    def __init__(self, model_fn):
        self.model_fn, self.conds = model_fn, []

    def __call__(self, x, t, cond):
        self.conds.append(cond.clone())
        return self.model_fn(x, t, cond)


class EmbeddingDenoiser(torch.nn.Module):
    """A tiny class-conditional network on (N, L, D): the class embedding is added to every frame."""

    def __init__(self, num_classes=3, width=D):
        super().__init__()
        torch.manual_seed(0)
        self.embed = torch.nn.Embedding(num_classes + 1, width)  # the last row: the null class
        self.mix = torch.nn.Linear(width, width)

    def forward(self, x, t, cond):
        cond = torch.where(cond < 0, self.embed.num_embeddings - 1, cond)
        return (self.mix(x.float() + self.embed(cond)[:, None]) * 0.1).to(x.dtype)


# ------------------------------------------------------------------------ 1. what model_fn returns
def tiny_unet(frames):
    """A 10k-parameter class-conditional UNet2DModel on segments (N, frames, 8, 8): the frames are its channels."""
    torch.manual_seed(0)
    return UNet2DModel(sample_size=8, in_channels=frames, out_channels=frames, block_out_channels=(8,),
                       layers_per_block=1, down_block_types=("DownBlock2D",), up_block_types=("UpBlock2D",),
                       norm_num_groups=4, num_class_embeds=3).eval()


def test_a_diffusers_unet_plugs_in_as_is():
    frames = 4
    unet = tiny_unet(frames)
    runs = {}
    for name, model_fn in {"output": lambda x, t, c: unet(x, t, class_labels=c),  # UNet2DOutput
                           "tuple": lambda x, t, c: unet(x, t, class_labels=c, return_dict=False),
                           "tensor": lambda x, t, c: unet(x, t, class_labels=c).sample}.items():
        sched = DDIMScheduler(prediction_type="epsilon", clip_sample=False)
        sampler = LongRangeSampler(model_fn, sched, segment_length=frames, overlap=2)
        runs[name] = sampler.sample(SRC, TGT, torch.tensor(2), num_segments=K, feature_dim=(8, 8),
                                    num_inference_steps=2, generator=torch.Generator().manual_seed(0), progress=False)
    assert runs["output"].segments.shape == (1, K, frames, 8, 8)
    assert torch.equal(runs["output"].segments, runs["tensor"].segments)
    assert torch.equal(runs["tuple"].segments, runs["tensor"].segments)


@pytest.mark.parametrize("name", SCHEDULERS)
def test_output_objects_and_tuples_give_the_tensor_result(name):
    make, ptype = SCHEDULERS[name]
    toy = toy_for(make(), ptype)
    wrappers = {"tensor": toy, "UNet2DOutput": lambda x, t, c: UNet2DOutput(sample=toy(x, t, c)),
                "namespace": lambda x, t, c: SimpleNamespace(sample=toy(x, t, c)),
                "tuple": lambda x, t, c: (toy(x, t, c),), "list": lambda x, t, c: [toy(x, t, c), None]}
    runs = {key: draw(LongRangeSampler(fn, make(), segment_length=L, overlap=OV)) for key, fn in wrappers.items()}
    for key, result in runs.items():
        assert torch.equal(result.segments, runs["tensor"].segments), key


@pytest.mark.parametrize(("returned", "got"), [
    (lambda x: {"sample": x}, "got a dict"),
    (lambda x: None, "got a NoneType"),
    (lambda x: ("eps", x), r"got a tuple of \(str, Tensor\)"),
    (lambda x: (), r"got a tuple of \(\)"),
    (lambda x: SimpleNamespace(sample=x.numpy()), "got a SimpleNamespace with a non-tensor `.sample`"),
])
def test_other_returns_are_refused_with_what_is_expected(returned, got):
    sampler = ddim_sampler(lambda x, t, c: returned(torch.zeros_like(x)))
    with pytest.raises(TypeError, match=r"model_fn must return the prediction shaped like x \(N, L, \*F\) as a "
                                        r"tensor, an output with a `.sample` tensor .* " + got):
        draw(sampler, steps=1)


def test_a_wrong_shape_is_still_named():
    sampler = ddim_sampler(lambda x, t, c: UNet2DOutput(sample=x[:, None]))
    with pytest.raises(ValueError, match=r"model_fn must return a prediction shaped like x \(7, 8, 3\), "
                                         r"got \(7, 1, 8, 3\)"):
        draw(sampler, steps=1)


# ------------------------------------------------------------------------ 2. per-sample conditions
@pytest.mark.parametrize("guidance", [ControlEnergyGuidance(guidance_scale=2.0), ScheduleGuidance("sine")],
                         ids=["mdpa", "sine"])
def test_each_batch_element_travels_between_its_own_pair(guidance):
    sources, targets = torch.tensor([0, 2, 1]), torch.tensor([1, 1, 0])
    latents = torch.randn((3, K, L, D), generator=torch.Generator().manual_seed(1), dtype=F64)
    sampler = ddim_sampler()
    batch = draw(sampler, source=sources, target=targets, null=NULL[None], batch_size=3, latents=latents,
                 guidance=guidance, per_sample=True, steps=8)
    for b in range(3):
        alone = draw(sampler, source=sources[b], target=targets[b], latents=latents[b:b + 1], guidance=guidance,
                     steps=8)
        torch.testing.assert_close(batch.segments[b:b + 1], alone.segments, rtol=0, atol=1e-12)
        torch.testing.assert_close(batch.weights[:, b:b + 1], alone.weights, rtol=0, atol=1e-12)
    means = batch.segments[..., 0].mean(dim=2)  # channel 0 of class 0 / 1 / 2: -1 / 1 / 0
    rise = means[:, -1] - means[:, 0]
    assert rise[0] > 1 and rise[1] > 0.5 and rise[2] < -1  # 0 -> 1, 2 -> 1, 1 -> 0


def test_per_sample_timelines_match_batch_one_runs():
    c0, c1, c2 = torch.tensor([0, 2]), torch.tensor([1, 0]), torch.tensor([2, 1])
    latents = torch.randn((2, 4, L, D), generator=torch.Generator().manual_seed(2), dtype=F64)
    sampler = ddim_sampler()
    timeline = [(c0, 0), (c1, 2), (c2, -1)]
    batch = draw(sampler, source=None, target=None, timeline=timeline, num_segments=4, batch_size=2, latents=latents,
                 null=torch.full((2,), NULL_CLASS), per_sample=True, guidance=ScheduleGuidance("linear"))
    for b in range(2):
        alone = draw(sampler, source=None, target=None, timeline=[(c[b], s) for c, s in timeline], num_segments=4,
                     latents=latents[b:b + 1], guidance=ScheduleGuidance("linear"))
        torch.testing.assert_close(batch.segments[b:b + 1], alone.segments, rtol=0, atol=1e-12)


def test_per_sample_conditions_reach_the_model_batch_major():
    sampler = ddim_sampler(Recorder(ddim_sampler().model_fn))
    # sample 0 gives each segment its own source (leading K axis after the batch axis); sample 1 shares source 2
    sources = torch.tensor([[0, 0, 2], [2, 2, 2]])
    draw(sampler, source=sources, target=torch.tensor([1, 0]), null=NULL[None], batch_size=2, per_sample=True,
         per_segment=None, guidance=ScheduleGuidance("linear"), steps=1)
    # with per_segment=None the target (B,) and the null (1,) are shared across the segments
    null, source, target = [-1] * 3 * 2, [0, 0, 2, 2], [1, 1, 0, 0]  # source: segments 0, 1; target: 1, 2
    assert sampler.model_fn.conds[0].tolist() == null + source + target


def test_per_sample_windows_and_streams():
    conds = segment_conditions(NULL[None], 5, torch.tensor([0, 2]), torch.tensor([1, 1]), batch_size=2)
    assert conds.per_sample and conds.source.shape == (2, 5)
    window = window_conditions(conds, 1, 3)
    assert window.per_sample and torch.equal(window.source, conds.source[:, 1:4]) and window.pins == {}
    sampler = ddim_sampler()
    streamed = list(sampler.stream(torch.tensor([0, 1]), torch.tensor([1, 0]), NULL[None], num_segments=5,
                                   window_segments=3, batch_size=2, feature_dim=D, num_inference_steps=6,
                                   generator=torch.Generator().manual_seed(0), progress=False, per_sample=True,
                                   dtype=F64))
    first, last = streamed[0].segment[..., 0].mean(dim=1), streamed[-1].segment[..., 0].mean(dim=1)
    assert first[0] < -0.5 < 0.5 < first[1] and last[0] > 0.5 > -0.5 > last[1]  # the two samples go opposite ways


def test_per_sample_conditions_need_their_batch_axis():
    sampler = ddim_sampler()
    pair = {"source": torch.tensor([0, 2]), "target": torch.tensor([1, 1]), "batch_size": 2, "per_sample": True}
    with pytest.raises(ValueError, match=r"per-sample `null` must have a leading batch axis of 2 \(or 1 to share it "
                                         r"across the batch, e.g. `null\[None\]`\), got shape \(\)"):
        draw(sampler, **pair)
    with pytest.raises(ValueError, match=r"per-sample `source` must have a leading batch axis of 3 .* shape \(2,\)"):
        draw(sampler, **{**pair, "batch_size": 3}, null=NULL[None])
    with pytest.raises(ValueError, match="per-segment `source` must have an axis after the batch axis of 3 segments"):
        draw(sampler, **{**pair, "source": torch.tensor([[0, 1], [1, 0]]), "target": torch.ones((2, K), dtype=int)},
             null=torch.full((1, K), NULL_CLASS), per_segment=True)


def test_a_batch_axis_without_per_sample_is_explained():
    sampler = ddim_sampler(EmbeddingDenoiser())
    pair = {"source": torch.tensor([0, 2]), "target": torch.tensor([1, 1]), "batch_size": 2}
    with pytest.raises(ValueError, match=r"must share one shape per segment, got \[\(\), \(2,\)\]; per-sample "
                                         r"conditions \(one per batch element\) need `per_sample=True`"):
        draw(sampler, **pair)
    with pytest.raises(RuntimeError) as info:  # every condition (2,): read as a feature shape, the model fails
        draw(sampler, **pair, null=torch.tensor([-1, -1]))
    note = "\n".join(info.value.__notes__)
    assert "model_fn(x, t, cond) with x (14, 8, 3) (N, L, *F), t (14,), cond (14, 2) (N, *S)" in note
    assert "pass per_sample=True" in note
    assert draw(sampler, **pair, null=torch.tensor([-1]), per_sample=True).segments.shape == (2, K, L, D)


# ------------------------------------------------------------------------ 3. feature_dim
def test_a_missing_feature_dim_is_named():
    sampler = ddim_sampler(EmbeddingDenoiser())
    with pytest.raises(ValueError, match=r"`feature_dim` is required: the trailing feature shape F of a frame"):
        sampler.sample(SRC, TGT, NULL, num_segments=K, num_inference_steps=1, progress=False)
    with pytest.raises(ValueError, match=r"`feature_dim` is required"):
        next(sampler.stream(SRC, TGT, NULL, num_segments=K, window_segments=2, num_inference_steps=1, progress=False))


def test_feature_dim_is_inferred_from_latents():
    latents = torch.randn((2, K, L, D), generator=torch.Generator().manual_seed(0), dtype=F64)
    sampler = ddim_sampler()
    given = draw(sampler, latents=latents, batch_size=2)
    inferred = draw(sampler, latents=latents, batch_size=2, feature_dim=None)
    assert torch.equal(inferred.segments, given.segments)
    with pytest.raises(ValueError, match=r"`latents` must be \(batch, segments, length, \*features\) = \(2, 3, 8, 2\)"):
        draw(sampler, latents=latents, batch_size=2, feature_dim=2)


def test_scalar_frames_take_an_explicit_empty_feature_dim():
    sampler = ddim_sampler(lambda x, t, c: torch.zeros_like(x))
    assert draw(sampler, feature_dim=(), steps=1).segments.shape == (1, K, L)


# ------------------------------------------------------------------------ 4. condition types
@pytest.mark.parametrize(("value", "got"), [(3.0, "got float 3.0"), ("walk", "got str 'walk'"),
                                            ([0, 2], r"got list \[0, 2\]"), (True, "got bool True")])
def test_non_tensor_conditions_are_refused(value, got):
    sampler = ddim_sampler()
    message = (r"`source` must be a tensor: a class id as torch.tensor\(3\) \(or the int 3\), an embedding as a "
               r"float tensor \(E,\), a feature window \(L, C\), or per-segment conditions .*" + got)
    with pytest.raises(TypeError, match=message):
        draw(sampler, source=value)


def test_none_in_a_timeline_is_refused_by_name():
    with pytest.raises(TypeError, match=r"`timeline\[1\]` must be a tensor: .* got None"):
        draw(ddim_sampler(), source=None, target=None, timeline=[(SRC, 0), (None, 1), (TGT, 2)])


def test_int_class_ids_are_long_tensors():
    assert as_condition(3, "source").dtype == torch.long and as_condition(3, "source").dim() == 0
    assert as_condition(np.int64(2), "source").tolist() == 2
    sampler = ddim_sampler()
    assert torch.equal(draw(sampler, source=0, target=1, null=-1).segments, draw(sampler).segments)


def test_float_embeddings_are_still_conditions():
    seen = []

    def embedding_model(x, t, cond):  # cond (N, E): a float embedding, here a shift per channel
        seen.append(cond)
        return x * 0.0 + cond[:, None, :] * 0.01

    sampler = ddim_sampler(embedding_model)
    draw(sampler, source=torch.tensor([1.0, 0.0, 0.0]), target=torch.tensor([0.0, 1.0, 0.0]),
         null=torch.zeros(3), steps=1)
    assert seen[0].dtype == torch.float32 and seen[0].shape == (3 * K - 2, 3)


# ------------------------------------------------------------------------ 5. prediction-type advice
def test_flow_matching_advice_is_possible():
    with pytest.raises(ValueError) as info:
        LongRangeSampler(lambda x, t, c: x, FlowMatchEulerDiscreteScheduler(), prediction_type="epsilon", **SIZES)
    message = str(info.value)
    assert "disagrees with FlowMatchEulerDiscreteScheduler, which expects 'flow'" in message
    assert "steps flow-velocity models only" in message and "has no prediction type to configure" in message
    assert ("use DDIMScheduler, DDPMScheduler or DPMSolverMultistepScheduler with prediction_type='epsilon'"
            in message)
    assert "configure the scheduler with" not in message
    LongRangeSampler(lambda x, t, c: x, DDIMScheduler(prediction_type="epsilon"), prediction_type="epsilon", **SIZES)


def test_diffusion_advice_is_a_working_call():
    for sched, ptype in ((DDIMScheduler(), "sample"), (DDPMScheduler(), "v_prediction"),
                         (DPMSolverMultistepScheduler(prediction_type="flow_prediction", use_flow_sigmas=True),
                          "epsilon")):
        with pytest.raises(ValueError, match=r"configure the scheduler with the model's prediction type: "
                                             rf"{type(sched).__name__}\.from_config\(scheduler\.config, ") as info:
            LongRangeSampler(lambda x, t, c: x, sched, prediction_type=ptype, **SIZES)
        advice = str(info.value).split(": ", 1)[1].rstrip(".")
        fixed = eval(advice, {type(sched).__name__: type(sched), "scheduler": sched})  # the advice as written
        assert LongRangeSampler(lambda x, t, c: x, fixed, prediction_type=ptype, **SIZES).prediction_type == ptype


def test_flow_model_advice_names_the_flow_schedulers():
    with pytest.raises(ValueError, match=r"a flow-velocity model needs a flow-matching scheduler: "
                                         r"FlowMatchEulerDiscreteScheduler\(\) or DPMSolverMultistepScheduler\("
                                         r"prediction_type='flow_prediction', use_flow_sigmas=True\)"):
        LongRangeSampler(lambda x, t, c: x, DDIMScheduler(), prediction_type="flow")
    with pytest.raises(ValueError, match=r"diffusers' 'flow_prediction' is 'flow' here"):
        LongRangeSampler(lambda x, t, c: x, DDIMScheduler(), prediction_type="flow_prediction")


# ------------------------------------------------------------------------ 6. the two denoiser contracts
def test_the_guider_loop_names_its_callable_apart_from_model_fn():
    doc = dpa_guidance.guidance.__doc__
    assert "denoise_segments(x, t, batch.class_labels)" in doc and "model_fn(x, t, batch" not in doc
    assert "It is not the sampler's ``model_fn(x, t, cond)``" in doc
    path = Path(__file__).resolve().parents[1] / "examples" / "diffusers_guider.py"
    example = runpy.run_path(str(path))  # not run as __main__: definitions only
    assert "denoise_segments" in example and "model_fn" not in example
