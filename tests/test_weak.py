"""Weak-model guidance: nothing changes with the model as its own weak twin; the mix is extrapolated exactly."""
import pytest
import torch
from diffusers import DDIMScheduler

from dpa_guidance import ControlEnergyGuidance, LongRangeSampler, ScheduleGuidance
from dpa_guidance.testing import GaussianClassModel
from dpa_guidance.weak import autoguided

MEANS = torch.tensor([[-1.0, 0.0], [1.0, 0.5]])


def _scheduler():
    return DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="epsilon", clip_sample=False)


def _sample(model_fn, guidance, scheduler):
    sampler = LongRangeSampler(model_fn, scheduler, segment_length=16, overlap=8, stitching="crossfade")
    return sampler.sample(source=torch.tensor(0), target=torch.tensor(1), null=torch.tensor(-1), num_segments=5,
                          batch_size=2, feature_dim=2, guidance=guidance, num_inference_steps=12,
                          generator=torch.Generator().manual_seed(0), progress=False)


@pytest.mark.parametrize("scale", [0.0, 0.5, 3.0])
@pytest.mark.parametrize("guidance", [ControlEnergyGuidance(guidance_scale=2.0), ScheduleGuidance("sine")])
def test_the_model_as_its_own_weak_twin_changes_nothing_at_any_scale(scale, guidance):
    scheduler = _scheduler()
    model = GaussianClassModel(MEANS, 16, prediction_type="epsilon", alphas_cumprod=scheduler.alphas_cumprod)
    plain = _sample(model, guidance, scheduler)
    twin = _sample(autoguided(model, model, scale), guidance, scheduler)
    assert torch.equal(plain.sequence, twin.sequence) and torch.equal(plain.weights, twin.weights)


def test_the_guided_mix_is_extrapolated_away_from_the_weak_models_mix():
    scheduler = _scheduler()
    strong = GaussianClassModel(MEANS, 16, prediction_type="epsilon", alphas_cumprod=scheduler.alphas_cumprod)
    weak = GaussianClassModel(0.5 * MEANS, 16, prediction_type="epsilon", alphas_cumprod=scheduler.alphas_cumprod)
    x, t = torch.randn(3, 16, 2), torch.full((3,), 400)
    cond = torch.tensor([-1, 0, 1])  # U, A, B rows of one segment
    s, w, scale = 2.0, 0.3, 0.7

    def mix(pred):
        U, A, B = pred
        return U + s * ((1 - w) * (A - U) + w * (B - U))

    guided = mix(autoguided(strong, weak, scale)(x, t, cond))
    expected = mix(strong(x, t, cond)) + scale * (mix(strong(x, t, cond)) - mix(weak(x, t, cond)))
    torch.testing.assert_close(guided, expected)


def test_outside_the_interval_the_weak_model_is_not_called():
    calls = []

    def strong(x, t, cond):
        return x + 1

    def weak(x, t, cond):
        calls.append(int(t[0]))
        return x

    fn = autoguided(strong, weak, 1.0, interval=(100, 500))
    x = torch.zeros(2, 4, 1)
    assert torch.equal(fn(x, torch.full((2,), 900), None), x + 1)
    assert torch.equal(fn(x, torch.full((2,), 300), None), x + 2)
    assert calls == [300]


def test_bad_weak_guidance_is_refused_by_name():
    with pytest.raises(ValueError, match="`scale` of the weak-model guidance"):
        autoguided(lambda *a: a[0], lambda *a: a[0], -1.0)
    with pytest.raises(ValueError, match="`interval` must be"):
        autoguided(lambda *a: a[0], lambda *a: a[0], 1.0, interval=(5, 1))
    fn = autoguided(lambda x, t, c: x, lambda x, t, c: x[:, :2], 1.0)
    with pytest.raises(ValueError, match="of the model's own kind"):
        fn(torch.zeros(1, 4, 3), torch.zeros(1), None)
