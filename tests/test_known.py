"""Known frames (RePaint-style continuation): exact reproduction, the replacement rule, the pull on their neighbours."""

import pytest
import torch
from conftest import gaussian_model
from diffusers import DDIMScheduler, DDPMScheduler, DPMSolverMultistepScheduler, FlowMatchEulerDiscreteScheduler

from dpa_guidance import ControlEnergyGuidance, KnownFrames, LongRangeSampler, ScheduleGuidance
from dpa_guidance.testing import NULL_CLASS, GaussianClassModel

L, OV, D, K = 12, 4, 3, 3
SRC, TGT, NULL = torch.tensor(0), torch.tensor(1), torch.tensor(NULL_CLASS)


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    pass


def make_scheduler(kind="ddim", ptype="sample"):
    if kind == "ddim":
        return DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type=ptype, clip_sample=False)
    if kind == "ddpm":
        return DDPMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type=ptype, clip_sample=False)
    if kind == "dpm":
        return DPMSolverMultistepScheduler(beta_schedule="squaredcos_cap_v2", prediction_type=ptype)
    return FlowMatchEulerDiscreteScheduler()


def sampler_for(sched, ptype="sample"):
    if ptype == "flow":  # flow matching: sigma = t / 1000, no alpha_bar table
        model = GaussianClassModel(gaussian_model(make_scheduler(), L, D).means, L, prediction_type="flow")
    else:
        model = gaussian_model(sched, L, D, ptype)
    return LongRangeSampler(model, sched, segment_length=L, overlap=OV)


def run(sampler, known, B=2, steps=6, eta=1.0, seed=0, guidance=None):
    return sampler.sample(SRC, TGT, NULL, num_segments=K, batch_size=B, feature_dim=D, num_inference_steps=steps,
                          guidance=ScheduleGuidance("linear") if guidance is None else guidance, eta=eta,
                          generator=torch.Generator().manual_seed(seed), progress=False, known=known)


def clip(frames, B=1, seed=3):
    return torch.randn(B, frames, D, generator=torch.Generator().manual_seed(seed))


def stitch(x):
    x = x.clone()
    for k in range(x.shape[1] - 1):
        x[:, k + 1, :OV] = x[:, k, L - OV:]
    return x


def test_from_sequence_lays_frames_on_the_overlapping_segments():
    values = clip(10)  # frames 0..9: all of segment 0's first 10, and segment 1's first 2 (it starts at frame 8)
    known = KnownFrames.from_sequence(values, K, L, OV)
    assert known.values.shape == (1, K, L, D) and known.mask.shape == (K, L)
    assert known.mask[0].tolist() == [True] * 10 + [False] * 2
    assert known.mask[1].tolist() == [True] * 2 + [False] * 10 and not known.mask[2].any()
    assert torch.equal(known.values[0, 0, :10], values[0]) and torch.equal(known.values[0, 1, :2], values[0, 8:])
    later = KnownFrames.from_sequence(values[:, :3], K, L, OV, start=17)  # frames 17..19: segment 1's 9..11
    assert later.mask.nonzero().tolist() == [[1, 9], [1, 10], [1, 11], [2, 1], [2, 2], [2, 3]]


@pytest.mark.parametrize("kind, ptype", [("ddim", "sample"), ("ddim", "epsilon"), ("ddim", "v_prediction"),
                                         ("ddpm", "sample"), ("ddpm", "epsilon"), ("dpm", "epsilon"),
                                         ("flow", "flow")])
def test_known_frames_are_reproduced_exactly_and_the_rest_is_sampled(kind, ptype):
    sched = make_scheduler(kind, ptype)
    sampler = sampler_for(sched, ptype)
    values = clip(10, B=2)
    known = KnownFrames.from_sequence(values, K, L, OV)
    a, b = run(sampler, known), run(sampler, known, seed=1)
    for result in (a, b):
        assert torch.equal(result.segments[:, 0, :10], values)
        assert torch.equal(result.segments[:, 1, :2], values[:, 8:])  # the known overlap frames, in both segments
        torch.testing.assert_close(result.sequence[:, :10], values)  # the cross-fade rounds, bit for bit or not
        for k in range(K - 1):
            assert torch.equal(result.segments[:, k + 1, :OV], result.segments[:, k, L - OV:])
        assert torch.isfinite(result.segments).all()
    assert not torch.equal(a.sequence[:, 10:], b.sequence[:, 10:])  # the unknown frames depend on the seed
    assert torch.equal(a.sequence, run(sampler, known).sequence)  # and the seed reproduces them


def test_cfgpp_and_mdpa_keep_the_known_frames():
    sampler = sampler_for(make_scheduler())
    values = clip(5)
    known = KnownFrames.from_sequence(values, K, L, OV)
    for guidance in (ControlEnergyGuidance(), ControlEnergyGuidance(mixing="cfg++", guidance_scale=0.6)):
        result = run(sampler, known, guidance=guidance)
        assert torch.equal(result.segments[:, 0, :5], values.expand(2, 5, D))


def test_each_step_replaces_the_known_frames_by_their_noised_values():
    """The sampler against a hand-written DDIM loop: step, noise the known frames to the next level, stitch."""
    sched = make_scheduler()
    model = gaussian_model(sched, L, D)
    values = clip(6)
    known = KnownFrames.from_sequence(values, K, L, OV)
    steps, B, eta, w = 5, 2, 1.0, torch.linspace(0, 1, K)
    g = torch.Generator().manual_seed(0)
    x = stitch(torch.randn((B, K, L, D), generator=g))
    sched.set_timesteps(steps)
    for i, t in enumerate(sched.timesteps):
        flat = x.flatten(0, 1)
        tt = t.expand(flat.shape[0])
        U, A, T = (model(flat, tt, c.expand(flat.shape[0])).reshape(x.shape) for c in (NULL, SRC, TGT))
        wk = w.reshape(1, K, 1, 1)
        pred = stitch(U + 2.0 * ((1 - wk) * (A - U) + wk * (T - U)))
        noise = stitch(torch.randn(x.shape, generator=g))
        x = sched.step(pred, t, x, eta=eta, variance_noise=noise).prev_sample
        if i < steps - 1:
            abar = sched.alphas_cumprod[int(t) - 1000 // steps]
            eps = stitch(torch.randn(x.shape, generator=g))
            noised = abar.sqrt() * known.values + (1 - abar).sqrt() * eps
        else:
            noised = known.values.expand_as(x)
        x = stitch(torch.where(known.mask[None, :, :, None], noised, x))
    result = run(LongRangeSampler(model, make_scheduler(), segment_length=L, overlap=OV), known, steps=steps,
                 guidance=ScheduleGuidance("linear", stitching="copy"))  # the hand loop copies
    torch.testing.assert_close(result.segments, x, rtol=1e-5, atol=1e-5)


def test_the_frames_after_the_known_ones_continue_them():
    """Known frames far from the class mean pull the next frames toward them, less and less with distance."""
    sched = make_scheduler()
    sampler = sampler_for(sched)
    model = sampler.model_fn
    mean = model.means[0, 0].float()  # segment 0 is pinned to class 0; guidance 1 samples that class
    delta = 0.6  # ~2.7 standard deviations of the class
    known = KnownFrames.from_sequence((mean + delta).expand(1, 6, D), K, L, OV)
    guidance = ScheduleGuidance("linear", guidance_scale=1.0)
    given = run(sampler, known, B=32, steps=20, guidance=guidance).segments[:, 0] - mean
    free = run(sampler, None, B=32, steps=20, guidance=guidance).segments[:, 0] - mean
    next_frames, far_frames = given[:, 6:8].mean(), given[:, 10:12].mean()
    assert next_frames > 0.25 * delta and next_frames > free[:, 6:8].mean() + 0.25 * delta
    assert far_frames < next_frames  # the pull fades with the distance (correlation length 4 frames)
    assert free[:, 6:8].mean().abs() < 0.15 * delta


def test_bad_known_frames_are_refused():
    sampler = sampler_for(make_scheduler())
    good = KnownFrames.from_sequence(clip(4), K, L, OV)
    with pytest.raises(ValueError, match="bool"):
        KnownFrames(good.values, good.mask.float())
    with pytest.raises(ValueError, match="like `known.mask`"):
        KnownFrames(good.values[:, :2], good.mask)
    nan = good.values.clone()
    nan[0, 0, 1, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN or inf on known frames"):
        KnownFrames(nan, good.mask)
    nan[0, 0, 1, 0] = good.values[0, 0, 1, 0]
    nan[0, 2, 5, 0] = float("nan")  # NaN on an unknown frame is ignored
    result = run(sampler, KnownFrames(nan, good.mask))
    assert torch.equal(result.segments[:, 0, :4], good.values[:, 0, :4].expand(2, 4, D))
    assert torch.isfinite(result.segments).all()
    with pytest.raises(ValueError, match=r"must be \(1 or 2, 3, 12, 3\)"):
        run(sampler, KnownFrames(torch.zeros(3, K, L, D), good.mask))
    with pytest.raises(ValueError, match=r"must be \(1 or 2, 3, 12, 3\)"):
        run(sampler, KnownFrames(torch.zeros(1, K, L, D + 1), good.mask))
    mask = good.mask.clone()
    mask[0, L - 1] = True  # segment 0's last frame is segment 1's frame 3, which is not marked known
    with pytest.raises(ValueError, match="disagree on the overlap of segments 0 and 1"):
        run(sampler, KnownFrames(good.values, mask))
    with pytest.raises(ValueError, match="must lie in the long sequence's 28 frames"):
        KnownFrames.from_sequence(clip(4), K, L, OV, start=25)
    with pytest.raises(TypeError, match="KnownFrames"):
        run(sampler, {0: clip(4)[0]})
