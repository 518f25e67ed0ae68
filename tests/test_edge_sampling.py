import pytest
import torch
from diffusers import DDIMScheduler

from dpa_edge.generation.sampler import (
    CPU_MODEL_CALL_SEGMENTS,
    NULL_CLASS,
    edge_sampling_preset,
    keep_mask_from_condition,
    make_model_fn,
    null_condition,
)
from dpa_edge.model.network import DanceDecoder
from dpa_edge.model.representation import (
    ROOT_CHANNELS,
    MinMaxNormalizer,
    feature_dim,
    rotation_projection,
    sampler_root_channels,
)
from dpa_guidance import ControlEnergyGuidance, LongRangeSampler
from dpa_guidance.schedules import guidance_scale_at

TINY = dict(seq_len=16, latent_dim=32, ff_size=64, num_layers=2, num_heads=4, dropout=0.0)
F = feature_dim(22)


def _class_model():
    torch.manual_seed(0)
    return DanceDecoder(nfeats=F, cond_feature_dim=None, num_classes=2, **TINY).eval()


def _feature_model():
    torch.manual_seed(0)
    return DanceDecoder(nfeats=F, cond_feature_dim=5, **TINY).eval()


def _x(batch, seed=0):
    return torch.randn(batch, 16, F, generator=torch.Generator().manual_seed(seed))


def test_class_model_fn_reads_the_null_class():
    model = _class_model()
    x, t = _x(3), torch.tensor([999, 500, 20])
    out = make_model_fn(model)(x, t, torch.tensor([NULL_CLASS, 0, 1]))
    torch.testing.assert_close(
        out[0], model(x, t, torch.tensor([0, 0, 0]), cond_drop_prob=1.0)[0], atol=1e-5, rtol=1e-5
    )
    torch.testing.assert_close(out[1:], model(x[1:], t[1:], torch.tensor([0, 1])), atol=1e-5, rtol=1e-5)
    assert null_condition(model).item() == NULL_CLASS and null_condition(model).dim() == 0


def test_feature_model_fn_reads_nan_windows_as_null():
    model = _feature_model()
    null = null_condition(model)
    assert null.shape == (16, 5) and torch.isnan(null).all()
    music = torch.randn(16, 5, generator=torch.Generator().manual_seed(1))
    x, t = _x(2), torch.tensor([700, 700])
    out = make_model_fn(model)(x, t, torch.stack((null, music)))
    torch.testing.assert_close(out[0], model(x, t, torch.zeros(2, 16, 5), cond_drop_prob=1.0)[0], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out[1], model(x[1:], t[1:], music[None])[0], atol=1e-5, rtol=1e-5)
    partial = music.clone()
    partial[3, 2] = float("nan")
    with pytest.raises(ValueError, match="`cond` item 1 is partly NaN"):
        keep_mask_from_condition(torch.stack((null, partial)), class_conditional=False)


def test_model_fn_refuses_training_mode_and_other_models():
    model = _class_model().train()
    with pytest.raises(RuntimeError, match="call model.eval"):
        make_model_fn(model)(_x(1), torch.tensor([3]), torch.tensor([0]))
    with pytest.raises(TypeError, match="must be a DanceDecoder"):
        make_model_fn(torch.nn.Linear(2, 2))


def _transition(model, generator_seed):
    scheduler = DDIMScheduler(
        beta_schedule="squaredcos_cap_v2",
        clip_sample=True,
        set_alpha_to_one=True,
        timestep_spacing="trailing",
        prediction_type="sample",
    )
    sampler = LongRangeSampler(
        make_model_fn(model),
        scheduler=scheduler,
        prediction_type="sample",
        segment_length=16,
        overlap=4,
        root_channels=ROOT_CHANNELS,
    )
    return sampler.sample(
        source=torch.tensor(0),
        target=torch.tensor(1),
        null=null_condition(model),
        num_segments=3,
        batch_size=1,
        feature_dim=F,
        guidance=ControlEnergyGuidance(),
        num_inference_steps=4,
        eta=1.0,
        generator=torch.Generator().manual_seed(generator_seed),
        progress=False,
    )


def test_three_segment_transition_end_to_end():
    model = _class_model()
    result = _transition(model, 0)
    assert result.segments.shape == (1, 3, 16, F)
    assert result.sequence.shape == (1, 16 + 2 * 12, F)
    assert result.weights.shape == (4, 1, 3)
    assert (result.weights[:, :, 0] == 0).all() and (result.weights[:, :, -1] == 1).all()
    assert ((result.weights >= 0) & (result.weights <= 1)).all()
    assert torch.isfinite(result.segments).all() and result.segments.abs().max() <= 1.0
    torch.testing.assert_close(result.segments[:, :-1, -4:], result.segments[:, 1:, :4], rtol=0, atol=0)
    assert torch.isfinite(result.energy).all() and (result.energy >= 0).all()
    again = _transition(model, 0)
    torch.testing.assert_close(again.sequence, result.sequence, rtol=0, atol=0)


def test_edge_preset_glue():
    preset = edge_sampling_preset(_class_model())
    assert preset.sampler.segment_length == 16 and preset.sampler.overlap == 8
    assert preset.sampler.root_channels == ROOT_CHANNELS and preset.num_inference_steps == 50
    with pytest.raises(ValueError, match=r"`segment_length` must be in \[1, 16\]"):
        edge_sampling_preset(_class_model(), segment_length=20)
    assert preset.sampler.denoised_fn is None  # EDGE's sampler as it is
    # model calls in chunks of at most CPU_MODEL_CALL_SEGMENTS on a CPU (faster there); a given size is kept
    assert preset.sampler.max_batch_size == CPU_MODEL_CALL_SEGMENTS
    assert edge_sampling_preset(_class_model(), max_batch_size=7).sampler.max_batch_size == 7
    x = torch.randn(64, F, generator=torch.Generator().manual_seed(0))
    normalizer = MinMaxNormalizer.fit(x)
    projected = edge_sampling_preset(_class_model(), normalizer=normalizer).sampler
    assert projected.root_channels == sampler_root_channels(normalizer)
    estimate = torch.rand(2, 3, 16, F, generator=torch.Generator().manual_seed(1)) * 2 - 1
    torch.testing.assert_close(projected.denoised_fn(estimate), rotation_projection(normalizer)(estimate))


def test_edge_ramp_is_edges_guidance_scale_registered_by_name():
    ramp = [guidance_scale_at("edge_ramp", i, 50) for i in range(50)]
    assert ramp[0] == 0.0 and ramp[-1] == 2.0 and max(ramp) == 2.0
    assert ramp[12] == pytest.approx(min(2.0, 4.0 * 12 / 49))
    assert ControlEnergyGuidance(guidance_scale="edge_ramp").guidance_scale_at(49, 50) == 2.0
