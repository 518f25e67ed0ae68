import pytest
import torch
from conftest import gaussian_model
from diffusers import DDIMScheduler, DDPMScheduler

from dpa_guidance import ControlEnergyGuidance, LongRangeSampler, ScheduleGuidance, assemble_segments, slice_windows
from dpa_guidance.testing import NULL_CLASS

L, OV, D = 12, 4, 3
SRC, TGT, NULL = torch.tensor(0), torch.tensor(1), torch.tensor(NULL_CLASS)


def scheduler(ptype="sample"):
    return DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type=ptype, clip_sample=False)


def run(sampler, guidance, K=4, B=2, steps=8, seed=0, **kw):
    return sampler.sample(SRC, TGT, NULL, num_segments=K, batch_size=B, feature_dim=D, guidance=guidance,
                          num_inference_steps=steps, generator=torch.Generator().manual_seed(seed),
                          progress=False, **kw)


def hand_loop(model, sched, weights, K, B, steps, eta, seed, s=2.0):
    """DDIM by hand, one segment at a time, with fixed weights and the same stitching."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn((B, K, L, D), generator=g)
    for k in range(K - 1):
        x[:, k + 1, :OV] = x[:, k, L - OV:]
    sched.set_timesteps(steps)
    for t in sched.timesteps:
        pred = torch.empty_like(x)
        for k in range(K):
            xk = x[:, k]
            tt = t.expand(B)
            U = model(xk, tt, NULL.expand(B))
            A = model(xk, tt, SRC.expand(B))
            T = model(xk, tt, TGT.expand(B))
            pred[:, k] = U + s * ((1 - weights[k]) * (A - U) + weights[k] * (T - U))
        for k in range(K - 1):
            pred[:, k + 1, :OV] = pred[:, k, L - OV:]
        noise = None
        if eta > 0:
            noise = torch.randn((B, K, L, D), generator=g)
            for k in range(K - 1):
                noise[:, k + 1, :OV] = noise[:, k, L - OV:]
        x = sched.step(pred, t, x, eta=eta, variance_noise=noise).prev_sample
        for k in range(K - 1):
            x[:, k + 1, :OV] = x[:, k, L - OV:]
    return x


@pytest.mark.parametrize("ptype", ["sample", "epsilon", "v_prediction"])
@pytest.mark.parametrize("eta", [0.0, 1.0])
def test_fixed_weights_equal_a_hand_written_ddim_loop(ptype, eta):
    sched = scheduler(ptype)
    model = gaussian_model(sched, L, D, ptype)
    sampler = LongRangeSampler(model, sched, segment_length=L, overlap=OV)
    result = run(sampler, ScheduleGuidance("linear", stitching="copy"), eta=eta)  # the hand loop copies
    w = torch.linspace(0, 1, 4)
    expected = hand_loop(model, scheduler(ptype), w, 4, 2, 8, eta, seed=0)
    torch.testing.assert_close(result.segments, expected, rtol=1e-5, atol=1e-5)
    assert torch.equal(result.weights, w.expand(8, 2, 4))


@pytest.mark.parametrize("guidance", [ControlEnergyGuidance(), ControlEnergyGuidance(solver="adam"),
                                      ScheduleGuidance("sine")])
def test_overlaps_are_bit_identical_and_seeded(guidance):
    sched = scheduler()
    sampler = LongRangeSampler(gaussian_model(sched, L, D), sched, segment_length=L, overlap=OV, root_channels=(0,))
    a = run(sampler, guidance, eta=1.0)
    b = run(sampler, guidance, eta=1.0)
    c = run(sampler, guidance, eta=1.0, seed=1)
    for k in range(3):
        assert torch.equal(a.segments[:, k + 1, :OV], a.segments[:, k, L - OV:])
    assert torch.equal(a.segments, b.segments) and torch.equal(a.weights, b.weights)
    assert not torch.equal(a.segments, c.segments)
    assert a.sequence.shape == (2, L + 3 * (L - OV), D)
    assert a.weights.shape == (8, 2, 4) and a.energy.shape == (8, 2) and a.objective.shape == (8, 2)
    assert torch.isfinite(a.objective).all()


def test_average_stitching_gives_both_segments_the_mean_of_their_mixes():
    from dpa_guidance.energy import stitch_overlaps

    x = torch.randn(2, 3, L, D, generator=torch.Generator().manual_seed(0))
    averaged = stitch_overlaps(x, OV, "average")
    for k in range(2):
        mean = 0.5 * (x[:, k, L - OV:] + x[:, k + 1, :OV])
        assert torch.equal(averaged[:, k, L - OV:], mean) and torch.equal(averaged[:, k + 1, :OV], mean)
        assert torch.equal(averaged[:, k, OV : L - OV], x[:, k, OV : L - OV])  # own frames untouched
    copied = stitch_overlaps(x, OV)
    assert torch.equal(copied[:, 1, :OV], x[:, 0, L - OV:]) and torch.equal(copied[:, 0], x[:, 0])
    wide = stitch_overlaps(x, 7, "average")  # hop 5: global frame 10 is held by all three segments
    torch.testing.assert_close(wide[:, 0, 10], (x[:, 0, 10] + x[:, 1, 5] + x[:, 2, 0]) / 3)
    assert torch.equal(wide[:, 0, 10], wide[:, 1, 5]) and torch.equal(wide[:, 1, 5], wide[:, 2, 0])
    with pytest.raises(ValueError, match="`stitching` must be one of"):
        ScheduleGuidance("linear", stitching="blend")
    sched = scheduler()
    model = gaussian_model(sched, L, D)
    sampler = LongRangeSampler(model, sched, segment_length=L, overlap=OV)
    for guidance in (ScheduleGuidance("linear", stitching="average"), ControlEnergyGuidance(stitching="average")):
        a = run(sampler, guidance, eta=1.0)
        b = run(sampler, guidance.new(stitching="copy"), eta=1.0)
        for k in range(3):
            assert torch.equal(a.segments[:, k + 1, :OV], a.segments[:, k, L - OV:])
        assert not torch.allclose(a.segments, b.segments)  # the option reaches the mix
    long = LongRangeSampler(model, sched, segment_length=L, overlap=7)
    wide = run(long, ScheduleGuidance("linear", stitching="average"), eta=1.0)
    for k in range(3):
        assert torch.equal(wide.segments[:, k + 1, :7], wide.segments[:, k, L - 7:])


def test_transition_moves_from_source_to_target_class():
    sched = scheduler()
    model = gaussian_model(sched, L, D)
    sampler = LongRangeSampler(model, sched, segment_length=L, overlap=OV)
    result = run(sampler, ControlEnergyGuidance(), K=5, B=8, steps=20)
    seg_means = result.segments.mean(dim=(0, 2))  # (K, D)
    d_src = (seg_means - model.means[0, 0].float()).norm(dim=-1)
    d_tgt = (seg_means - model.means[1, 0].float()).norm(dim=-1)
    assert d_src[0] < d_tgt[0] and d_tgt[-1] < d_src[-1]
    assert (result.weights[:, :, 0] == 0).all() and (result.weights[:, :, -1] == 1).all()


class CountingModel:
    def __init__(self, model):
        self.model, self.items, self.calls, self.conds = model, 0, 0, []

    def __call__(self, x, t, cond):
        self.items += x.shape[0]
        self.calls += 1
        self.conds.append(cond.clone())
        return self.model(x, t, cond)


def test_one_model_call_per_step_skips_pinned_predictions_and_chunks():
    sched = scheduler()
    counting = CountingModel(gaussian_model(sched, L, D))
    sampler = LongRangeSampler(counting, sched, segment_length=L, overlap=OV)
    full = run(sampler, ControlEnergyGuidance(), K=5, B=2, steps=3)
    assert counting.calls == 3 and counting.items == 3 * 2 * (3 * 5 - 2)
    chunked = CountingModel(counting.model)
    sampler = LongRangeSampler(chunked, sched, segment_length=L, overlap=OV, max_batch_size=7)
    result = run(sampler, ControlEnergyGuidance(), K=5, B=2, steps=3)
    assert chunked.calls == 3 * 4  # 26 items in the fewest chunks of at most 7, of equal sizes to one
    assert [len(c) for c in chunked.conds[:4]] == [6, 7, 6, 7]
    torch.testing.assert_close(result.segments, full.segments)


def test_per_segment_conditions_reach_the_model():
    sched = scheduler()
    counting = CountingModel(gaussian_model(sched, L, D))
    sampler = LongRangeSampler(counting, sched, segment_length=L, overlap=OV)
    sampler.sample(torch.tensor([0, 0, 2]), torch.tensor([1, 2, 1]), NULL, num_segments=3, batch_size=1,
                   feature_dim=D, num_inference_steps=1, progress=False)
    # uncond for 3 segments, source for segments 0 and 1, target for segments 1 and 2
    assert counting.conds[0].tolist() == [-1, -1, -1, 0, 0, 2, 1]


def test_ddpm_runs_with_state_constraint():
    sched = DDPMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="sample", clip_sample=False)
    sampler = LongRangeSampler(gaussian_model(sched, L, D), sched, segment_length=L, overlap=OV)
    result = run(sampler, ControlEnergyGuidance(), steps=6)
    for k in range(3):
        assert torch.equal(result.segments[:, k + 1, :OV], result.segments[:, k, L - OV:])
    assert torch.isfinite(result.segments).all()


def test_latents_replace_the_initial_noise():
    sched = scheduler()
    sampler = LongRangeSampler(gaussian_model(sched, L, D), sched, segment_length=L, overlap=OV)
    latents = torch.randn(2, 4, L, D, generator=torch.Generator().manual_seed(5))
    a = run(sampler, ControlEnergyGuidance(), latents=latents, seed=0)
    b = run(sampler, ControlEnergyGuidance(), latents=latents, seed=1)
    torch.testing.assert_close(a.segments, b.segments)  # eta 0: only the latents matter


def test_assembly_and_slicing_conserve_frames():
    seg = torch.randn(2, 4, L, D)
    for k in range(3):
        seg[:, k + 1, :OV] = seg[:, k, L - OV:]
    seq = assemble_segments(seg, OV)
    assert seq.shape == (2, L + 3 * (L - OV), D)
    for k in range(4):
        torch.testing.assert_close(seq[:, k * (L - OV): k * (L - OV) + L], seg[:, k])
    windows = slice_windows(seq, L, L - OV)
    torch.testing.assert_close(windows, seg)


def nan_model(x, t, cond):
    out = torch.zeros_like(x)
    if int(t[0]) < 500:
        out[0, 0, 0] = float("nan")
    return out


def test_bad_inputs_are_refused():
    sched = scheduler()
    model = gaussian_model(sched, L, D)
    with pytest.raises(ValueError, match="overlap"):
        LongRangeSampler(model, sched, segment_length=L, overlap=L)
    with pytest.raises(ValueError, match="overlap"):
        LongRangeSampler(model, sched, segment_length=L, overlap=-1)
    with pytest.raises(ValueError, match="prediction_type"):
        LongRangeSampler(model, sched, prediction_type="score", segment_length=L, overlap=OV)
    with pytest.raises(ValueError, match="disagrees"):
        LongRangeSampler(model, sched, prediction_type="epsilon", segment_length=L, overlap=OV)
    sampler = LongRangeSampler(model, sched, segment_length=L, overlap=OV)
    with pytest.raises(ValueError, match="num_segments"):
        run(sampler, None, K=1)
    with pytest.raises(ValueError, match="num_inference_steps"):
        run(sampler, None, steps=0)
    with pytest.raises(ValueError, match="latents"):
        run(sampler, None, latents=torch.zeros(2, 4, L, D + 1))
    with pytest.raises(ValueError, match="solver"):
        ControlEnergyGuidance(solver="lbfgs")
    with pytest.raises(ValueError, match="lam"):
        ControlEnergyGuidance(lam=-1.0)
    with pytest.raises(ValueError, match=r"NaN or inf at step \d+"):
        run(LongRangeSampler(nan_model, sched, segment_length=L, overlap=OV), None)


@pytest.mark.parametrize("length", [12, 13])
def test_in_place_stitching_equals_the_overlap_add_bit_for_bit(length):
    from dpa_guidance.stitching import BLEND_WINDOWS, STITCHINGS, overlap_add, split_segments, stitch_overlaps_

    for overlap in range(length):  # o <= L / 2 takes the two-segment path, wider overlaps the general one
        for stitching in STITCHINGS:
            for window in BLEND_WINDOWS:
                x = torch.randn(2, 5, length, 3, generator=torch.Generator().manual_seed(overlap))
                expected = x if overlap == 0 else split_segments(overlap_add(x, overlap, stitching, window),
                                                                 length, overlap)
                assert torch.equal(stitch_overlaps_(x.clone(), overlap, stitching, window), expected)


def test_the_sampler_leaves_the_callers_latents_alone():
    sched = scheduler()
    sampler = LongRangeSampler(gaussian_model(sched, L, D), sched, segment_length=L, overlap=OV)
    latents = torch.randn(2, 4, L, D, generator=torch.Generator().manual_seed(5))  # overlaps disagree
    kept = latents.clone()
    run(sampler, ScheduleGuidance("sine", stitching="crossfade"), latents=latents)
    assert torch.equal(latents, kept)


def test_records_are_those_of_the_direct_formulas():
    sched = scheduler()
    model = gaussian_model(sched, L, D)
    seen = []
    sampler = LongRangeSampler(model, sched, segment_length=L, overlap=OV, root_channels=(0,))
    for guidance in (ScheduleGuidance("sine"), ControlEnergyGuidance(), ControlEnergyGuidance(solver="adam")):
        original = guidance.mix

        def mix(*args, _original=original, **kwargs):
            prediction, problem, record = _original(*args, **kwargs)
            seen.append((problem, record))
            return prediction, problem, record

        guidance.mix = mix
        run(sampler, guidance, steps=4, eta=1.0)
    for problem, record in seen:  # the sampler's records (Grams or one pass over P) against term-by-term ones
        w = record.weights
        torch.testing.assert_close(record.energy, problem.energy(w).double().clamp_min(0), rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(record.overlap_cost, problem.overlap_cost(w).double().clamp_min(0), rtol=1e-4,
                                   atol=1e-6)
        torch.testing.assert_close(record.objective, problem.objective(w).double(), rtol=1e-4, atol=1e-6)


def test_a_nan_is_reported_with_its_step_when_checked_at_once_or_at_the_end():
    from dpa_guidance.sampling import _FiniteCheck

    timesteps = torch.tensor([900, 500, 100])
    for device in ("cpu", "meta"):  # "meta": any non-CPU device, whose verdicts wait for the end of the run
        check = _FiniteCheck(torch.device(device))
        check.check(torch.ones(2, 3), 0, timesteps[0])
        bad = torch.ones(2, 3)
        bad[1, 2] = float("inf")
        if check.eager:
            with pytest.raises(ValueError, match=r"NaN or inf at step 1 \(timestep 500\)"):
                check.check(bad, 1, timesteps[1])
            continue
        check.check(bad, 1, timesteps[1])  # no host read here
        check.check(torch.full((2, 3), float("nan")), 2, timesteps[2])
        with pytest.raises(ValueError, match=r"NaN or inf at step 1 \(timestep 500\)"):
            check.finish(timesteps)
    huge = torch.full((4,), 3e38)  # the sum overflows, the values are finite: not refused
    _FiniteCheck(torch.device("cpu")).check(huge, 0, timesteps[0])


@pytest.mark.parametrize("guidance", [ControlEnergyGuidance(), ControlEnergyGuidance(solver="adam"),
                                      ScheduleGuidance("sine"), ScheduleGuidance("linear", stitching="crossfade")])
def test_every_guidance_reports_the_models_nan_with_its_step(guidance):
    sched = scheduler()
    sampler = LongRangeSampler(nan_model, sched, segment_length=L, overlap=OV)
    with pytest.raises(ValueError, match=r"model_fn returned NaN or inf at step \d+ \(timestep \d+\)"):
        run(sampler, guidance)
