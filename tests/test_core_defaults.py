"""Core defaults that suit any model: crossfade stitching owned by the guidance, sizes given, labels explained."""

import pytest
import torch

from dpa_edge.generation.preset import SamplingPreset, edge_preset
from dpa_guidance import ControlEnergyGuidance, LongRangeSampler, ScheduleGuidance
from dpa_guidance.stitching import DEFAULT_STITCHING
from dpa_guidance.testing import NULL_CLASS, GaussianClassModel

L, OV, D = 8, 3, 2


def toy(sched):
    return GaussianClassModel(torch.tensor([[-1.0, 0.5], [1.0, -0.5]]), L, alphas_cumprod=sched.alphas_cumprod)


NULL = torch.tensor(NULL_CLASS)


def run(sampler, guidance=None, null=NULL, **kwargs):
    return sampler.sample(torch.tensor(0), torch.tensor(1), null, num_segments=3, feature_dim=D, guidance=guidance,
                          num_inference_steps=3, progress=False, generator=torch.Generator().manual_seed(0), **kwargs)


def test_every_guider_and_preset_crossfades_by_default():
    assert DEFAULT_STITCHING == "crossfade"
    for guider in (ControlEnergyGuidance(), ScheduleGuidance()):
        assert guider.config.stitching == DEFAULT_STITCHING
    assert SamplingPreset.__dataclass_fields__["stitching"].default == DEFAULT_STITCHING
    assert edge_preset(lambda x, t, c: x).stitching == DEFAULT_STITCHING


def test_the_sampler_has_no_segment_sizes_of_its_own(ddim):
    with pytest.raises(ValueError, match=r"`segment_length` and `overlap` are required: L, the frames of one segment"):
        LongRangeSampler(toy(ddim), ddim)
    with pytest.raises(ValueError, match=r"`segment_length` and `overlap` are required"):
        LongRangeSampler(toy(ddim), ddim, segment_length=L)
    assert edge_preset(lambda x, t, c: x).sampler.segment_length == 150  # a preset gives its model's


def test_the_guidance_alone_decides_the_stitching(ddim):
    guided = run(LongRangeSampler(toy(ddim), ddim, segment_length=L, overlap=OV), ScheduleGuidance("linear"))
    checked = run(LongRangeSampler(toy(ddim), ddim, segment_length=L, overlap=OV, stitching="crossfade"),
                  ScheduleGuidance("linear"))
    assert torch.equal(guided.segments, checked.segments)  # a sampler's stitching that agrees is a check only
    copying = LongRangeSampler(toy(ddim), ddim, segment_length=L, overlap=OV, stitching="copy")
    with pytest.raises(ValueError, match=r"LongRangeSampler\(\.\.\., stitching='copy'\) but the guidance's stitching "
                                         r"is 'crossfade': the guidance alone decides it"):
        run(copying, ScheduleGuidance("linear"))
    assert torch.equal(run(copying, ScheduleGuidance("linear", stitching="copy")).segments,
                       run(LongRangeSampler(toy(ddim), ddim, segment_length=L, overlap=OV),
                           ScheduleGuidance("linear", stitching="copy")).segments)


class Embedded(torch.nn.Module):
    """A denoiser with a real class embedding of 2 labels plus its own null label 2 (no -1)."""

    def __init__(self):
        super().__init__()
        self.embedding = torch.nn.Embedding(3, D)

    def forward(self, x, t, cond):
        return x * 0.5 + self.embedding(cond)[:, None, :]


def test_a_null_label_the_model_does_not_have_is_explained(ddim):
    sampler = LongRangeSampler(Embedded(), ddim, segment_length=L, overlap=OV)
    with pytest.raises(ValueError, match=r"model_fn raised IndexError: .*\(conditions from -1 to 1\)\. .*`null` is "
                                         r"your model's own unconditional label"):
        run(sampler)
    assert torch.isfinite(run(sampler, null=torch.tensor(2)).segments).all()  # its own null label


def test_a_segment_length_the_model_cannot_take_is_hinted(ddim):
    linear = torch.nn.Linear(L * D, L * D)

    def model_fn(x, t, cond):
        return linear(x.flatten(1)).reshape(x.shape)

    sampler = LongRangeSampler(model_fn, ddim, segment_length=L + 2, overlap=OV)
    with pytest.raises(RuntimeError) as info:
        run(sampler)
    assert "segment_length=10: is it a length your model takes (its window length)?" in "".join(info.value.__notes__)
