"""The residual blend of known frames (``KnownFrames.blend_frames``): exact known frames, a smooth junction."""

import math

import pytest
import torch
from conftest import gaussian_model
from diffusers import DDIMScheduler

import dpa_guidance.sampling as sampling
from dpa_guidance import KnownFrames, LongRangeSampler, ScheduleGuidance
from dpa_guidance.known import blend_weights, finish_known, impose_known
from dpa_guidance.stitching import overlap_add
from dpa_guidance.testing import NULL_CLASS

L, OV, D, K = 12, 4, 3, 3
T = L + (K - 1) * (L - OV)  # 28 frames of the long sequence
SRC, TGT, NULL = torch.tensor(0), torch.tensor(1), torch.tensor(NULL_CLASS)


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    pass


def stitched_state(B=2, seed=0):
    x = torch.randn(B, K, L, D, generator=torch.Generator().manual_seed(seed))
    for k in range(K - 1):
        x[:, k + 1, :OV] = x[:, k, L - OV:]
    return x


def two_blocks(first, second_start, second_frames, blend):
    """Known frames 0..first-1 and second_start.. (second_frames of them), random values, one KnownFrames."""
    g = torch.Generator().manual_seed(5)
    a = KnownFrames.from_sequence(torch.randn(1, first, D, generator=g), K, L, OV)
    c = KnownFrames.from_sequence(torch.randn(1, second_frames, D, generator=g), K, L, OV, start=second_start)
    values = torch.where(a.mask[None, :, :, None], a.values, c.values)
    return KnownFrames(values, a.mask | c.mask, blend_frames=blend)


def test_blend_weights_are_the_raised_cosine():
    b = 5
    w = blend_weights(b, dtype=torch.float64)
    expected = [(1 + math.cos(math.pi * (i + 1) / (b + 1))) / 2 for i in range(b)]
    torch.testing.assert_close(w, torch.tensor(expected, dtype=torch.float64))
    assert (w[1:] < w[:-1]).all() and 0 < w[-1] and w[0] < 1
    assert blend_weights(0).shape == (0,)


def test_finish_known_sets_the_known_frames_and_fades_the_residual_into_their_neighbours():
    b = 3
    known = two_blocks(6, 17, 3, b)  # known frames 0..5 and 17..19
    x = stitched_state()
    out = finish_known(x, known, OV)
    seq_x, seq_out = overlap_add(x, OV), overlap_add(out, OV)
    targets, mask = overlap_add(known.values, OV)[0], overlap_add(known.mask[None], OV)[0]
    for k in range(K - 1):  # the segments agree on their overlaps
        assert torch.equal(out[:, k + 1, :OV], out[:, k, L - OV:])
    assert torch.equal(out[:, known.mask], known.values[:, known.mask].expand(2, -1, D))  # exactly, every copy
    residual = targets - seq_x
    w = blend_weights(b)
    torch.testing.assert_close(seq_out[:, 6:9] - seq_x[:, 6:9], w[None, :, None] * residual[:, 5:6])
    torch.testing.assert_close(seq_out[:, 14:17] - seq_x[:, 14:17], w.flip(0)[None, :, None] * residual[:, 17:18])
    torch.testing.assert_close(seq_out[:, 20:23] - seq_x[:, 20:23], w[None, :, None] * residual[:, 19:20])
    untouched = torch.ones(T, dtype=torch.bool)
    untouched[list(range(0, 9)) + list(range(14, 23))] = False
    assert torch.equal(seq_out[:, untouched], seq_x[:, untouched])  # farther than b frames: bit for bit
    assert mask[:6].all() and mask[17:20].all() and mask.sum() == 9


def test_fades_that_meet_in_a_short_gap_are_scaled_to_sum_to_one():
    b = 4
    known = two_blocks(6, 8, 2, b)  # a gap of frames 6 and 7
    x = stitched_state()
    seq_x, seq_out = overlap_add(x, OV), overlap_add(finish_known(x, known, OV), OV)
    residual = overlap_add(known.values, OV) - seq_x
    w = blend_weights(b)
    for frame, (wb, wa) in ((6, (w[0], w[1])), (7, (w[1], w[0]))):
        expected = (wb * residual[:, 5] + wa * residual[:, 8]) / (wb + wa)
        torch.testing.assert_close(seq_out[:, frame] - seq_x[:, frame], expected)
    # a constant residual stays that constant across the gap (no overshoot)
    constant = finish_known(x[:1], KnownFrames(x[:1] + 0.3, known.mask, blend_frames=b), OV)
    torch.testing.assert_close(overlap_add(constant, OV)[:, 6:8], overlap_add(x[:1], OV)[:, 6:8] + 0.3)


def test_no_blend_is_the_plain_replacement():
    known = two_blocks(6, 17, 3, 0)
    x = stitched_state()
    assert torch.equal(finish_known(x, known, OV), impose_known(x, known, None))


def test_a_negative_or_non_integer_blend_is_refused():
    values = torch.zeros(1, 4, D)
    for bad in (-1, 1.5, True, "3"):
        with pytest.raises(ValueError, match="`blend_frames` must be an integer >= 0"):
            KnownFrames.from_sequence(values, K, L, OV, blend_frames=bad)
    good = KnownFrames.from_sequence(values, K, L, OV)
    assert good.blend_frames == 0
    with pytest.raises(ValueError, match="`blend_frames` must be an integer >= 0"):
        KnownFrames(good.values, good.mask, blend_frames=-2)
    with pytest.raises(ValueError, match=">= 0"):
        blend_weights(-1)


# ----------------------------------------------------------------------------------------------- the sampler
def trailing_sampler():
    """EDGE's spacing: the last step starts from a noisy level, so the final estimate of the known frames errs."""
    sched = DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="sample", clip_sample=False,
                          timestep_spacing="trailing")
    return LongRangeSampler(gaussian_model(sched, L, D), sched, segment_length=L, overlap=OV)


def run(sampler, known, B=32, steps=4, seed=0):
    return sampler.sample(SRC, TGT, NULL, num_segments=K, batch_size=B, feature_dim=D, num_inference_steps=steps,
                          guidance=ScheduleGuidance("linear", guidance_scale=1.0), eta=1.0,
                          generator=torch.Generator().manual_seed(seed), progress=False, known=known)


def offset_known(sampler, n, blend):
    mean = sampler.model_fn.means[0, 0].float()  # segment 0 is pinned to class 0
    return KnownFrames.from_sequence((mean + 0.6).expand(1, n, D), K, L, OV, blend_frames=blend)  # ~2.7 std off


def test_without_blend_the_sampler_is_unchanged(monkeypatch):
    sampler, n = trailing_sampler(), 6
    known = offset_known(sampler, n, 0)
    result = run(sampler, known, B=4)
    monkeypatch.setattr(sampling, "finish_known", lambda x, known, overlap: impose_known(x, known, None))
    before = run(sampler, known, B=4)  # the end as it was: the known frames set, nothing else
    assert torch.equal(result.segments, before.segments) and torch.equal(result.sequence, before.sequence)


def test_the_blend_smooths_the_junction_and_keeps_the_known_frames():
    sampler, n, b = trailing_sampler(), 6, 4
    plain, blended = (run(sampler, offset_known(sampler, n, blend)) for blend in (0, b))
    known = offset_known(sampler, n, b)
    assert torch.equal(blended.segments[:, known.mask], known.values[:, known.mask].expand(32, -1, D))
    assert torch.equal(blended.segments[:, 0, :n], known.values[:, 0, :n].expand(32, n, D))
    far = n + b  # sequence frames n + b .. are more than b frames from the known block
    assert torch.equal(blended.segments[:, 0, far:], plain.segments[:, 0, far:])
    assert torch.equal(overlap_add(blended.segments, OV)[:, far:], overlap_add(plain.segments, OV)[:, far:])

    def junction(result):  # mean |second difference| at frames n - 1 and n, and on segment 0's frames after both
        s = result.segments[:, 0]
        d2 = s[:, 2:] - 2 * s[:, 1:-1] + s[:, :-2]  # d2[:, j] is centred on frame j + 1
        return d2[:, n - 2 : n].abs().mean(), d2[:, n + 1 :].abs().mean()

    (jump, interior), (smooth, smooth_interior) = junction(plain), junction(blended)
    assert jump > 4 * interior  # the case has a clear jump without the blend
    assert smooth < 0.3 * jump and smooth < 3 * interior  # ~0.08 against ~0.40 without, ~0.04 in the interior
    assert smooth_interior < 2 * interior  # the fade adds little curvature of its own
