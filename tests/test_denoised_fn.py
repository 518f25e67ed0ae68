"""`LongRangeSampler(denoised_fn=...)`: a function of the x0 estimate applied before every scheduler step."""

import pytest
import torch
from conftest import gaussian_model
from diffusers import DDIMScheduler

from dpa_guidance import LongRangeSampler, ScheduleGuidance
from dpa_guidance.testing import NULL_CLASS

L, OV, D = 12, 6, 3
SRC, TGT, NULL = torch.tensor(0), torch.tensor(1), torch.tensor(NULL_CLASS)


def _sample(prediction_type, denoised_fn=None, stitching="crossfade"):
    sched = DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type=prediction_type, clip_sample=False,
                          set_alpha_to_one=True)
    sampler = LongRangeSampler(gaussian_model(sched, L, D, prediction_type=prediction_type), sched,
                               segment_length=L, overlap=OV, denoised_fn=denoised_fn)
    return sampler.sample(SRC, TGT, NULL, num_segments=4, batch_size=2, feature_dim=D,
                          guidance=ScheduleGuidance("linear", stitching=stitching), num_inference_steps=6, eta=1.0,
                          generator=torch.Generator().manual_seed(0), progress=False, dtype=torch.float64)


@pytest.mark.parametrize("prediction_type", ["sample", "epsilon", "v_prediction"])
def test_identity_changes_nothing_and_a_constant_x0_is_the_result(prediction_type):
    plain = _sample(prediction_type)
    same = _sample(prediction_type, lambda x0: x0.clone())
    torch.testing.assert_close(same.segments, plain.segments, rtol=1e-9, atol=1e-9)
    target = torch.full((1, 1, 1, D), 0.25, dtype=torch.float64)
    pinned = _sample(prediction_type, lambda x0: target.expand_as(x0).clone())  # the last step lands on x0
    torch.testing.assert_close(pinned.segments, target.expand_as(pinned.segments), rtol=0, atol=1e-6)


def test_a_per_frame_function_keeps_the_overlaps_identical():
    out = _sample("epsilon", lambda x0: x0.clamp(-0.2, 0.2)).segments
    assert out.abs().max() <= 0.2 + 1e-6
    for k in range(3):
        assert torch.equal(out[:, k, L - OV:], out[:, k + 1, :OV])


def test_a_non_callable_is_refused():
    sched = DDIMScheduler(prediction_type="sample")
    with pytest.raises(TypeError, match="`denoised_fn` must be None or callable"):
        LongRangeSampler(lambda x, t, c: x, sched, segment_length=L, overlap=OV, denoised_fn=3)
