import math

import pytest
import torch
from conftest import gaussian_model, make_problem_tensors

from dpa_edge.generation.preset import edge_preset, edge_scheduler
from dpa_guidance import ControlEnergyGuidance, LongRangeSampler, ScheduleGuidance
from dpa_guidance.energy import MixingProblem
from dpa_guidance.stitching import fade_in, overlap_add, segment_windows, split_segments, stitch_overlaps
from dpa_guidance.testing import NULL_CLASS

L, OV, D = 12, 6, 3
SRC, TGT, NULL = torch.tensor(0), torch.tensor(1), torch.tensor(NULL_CLASS)


def cut(sequence, K, L, o):
    return torch.stack([sequence[:, k * (L - o): k * (L - o) + L] for k in range(K)], 1)


def smooth(T, B=2, D=D, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(T, dtype=dtype)[None, :, None]
    freq, phase = torch.rand(B, 1, D, generator=g, dtype=dtype) * 0.2, torch.rand(B, 1, D, generator=g, dtype=dtype)
    return torch.sin(freq * t + 6 * phase)


@pytest.mark.parametrize("o", [1, 4, 6, 9])
@pytest.mark.parametrize("stitching,window", [("copy", "cosine"), ("average", "cosine"), ("crossfade", "cosine"),
                                              ("crossfade", "linear")])
def test_copies_of_one_signal_come_back_unchanged(o, stitching, window):
    K = 4
    signal = smooth(L + (K - 1) * (L - o))
    segments = cut(signal, K, L, o)
    torch.testing.assert_close(overlap_add(segments, o, stitching, window), signal, rtol=0, atol=1e-12)
    torch.testing.assert_close(stitch_overlaps(segments, o, stitching, window), segments, rtol=0, atol=1e-12)


def test_crossfade_of_two_signals_has_no_jump_where_copy_has_one():
    """Segment k is cut from its own smooth signal (offset by k): copy jumps where k+1's frames resume."""
    K, o = 4, 6
    T = L + (K - 1) * (L - o)
    segments = torch.stack([cut(smooth(T) + 0.5 * k, K, L, o)[:, k] for k in range(K)], 1)

    def worst_jump(stitching, window="cosine"):
        sequence = overlap_add(segments, o, stitching, window)
        return (sequence[:, 2:] - 2 * sequence[:, 1:-1] + sequence[:, :-2]).abs().max().item()

    interior = (segments[:, :, 2:] - 2 * segments[:, :, 1:-1] + segments[:, :, :-2]).abs().max().item()
    assert worst_jump("copy") > 0.4  # the 0.5 offset appears in one frame
    assert worst_jump("crossfade", "linear") < 0.2  # spread over the overlap
    assert worst_jump("crossfade", "cosine") < 0.1 + interior  # zero-slope ramp: ~ (pi / (o + 1))^2 / 4 of 0.5
    stitched = stitch_overlaps(segments, o, "crossfade")
    for k in range(K - 1):
        assert torch.equal(stitched[:, k, L - o:], stitched[:, k + 1, :o])


def test_copy_is_exact_for_every_overlap_and_windows_are_a_partition_of_unity():
    x = torch.randn(2, 5, L, D, generator=torch.Generator().manual_seed(1))
    for o in range(L):
        copied = stitch_overlaps(x, o)
        expected = x.clone()
        for k in range(4):
            expected[:, k + 1, :o] = expected[:, k, L - o:]
        assert torch.equal(copied, expected)
        for stitching in ("average", "crossfade"):
            windows = segment_windows(5, L, o, stitching, dtype=torch.float64)
            norm = torch.zeros(L + 4 * (L - o), dtype=torch.float64)
            for k in range(5):
                norm[k * (L - o): k * (L - o) + L] += windows[k]
            assert (norm > 0).all()
            if stitching == "crossfade" and 2 * o <= L:
                torch.testing.assert_close(norm, torch.ones_like(norm))  # the ramps sum to 1: no renormalising
    ramp = fade_in(5, "cosine", dtype=torch.float64)
    torch.testing.assert_close(ramp + ramp.flip(0), torch.ones(5, dtype=torch.float64))
    assert torch.equal(split_segments(overlap_add(x, 3), L, 3), stitch_overlaps(x, 3))


def test_stitched_noise_keeps_unit_variance_and_blending_it_would_not():
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(20000, 3, L, 1, generator=g)
    copied = stitch_overlaps(noise, OV)  # what the sampler does with the noise and the state
    torch.testing.assert_close(copied.var(dim=0).flatten(), torch.ones(3 * L), rtol=0, atol=0.04)
    blended = stitch_overlaps(noise, OV, "crossfade", "linear")  # why it does not: the middle loses variance
    assert blended.var(dim=0)[1, OV // 2].item() < 0.6


def test_junction_cost_equals_its_direct_evaluation_and_is_in_the_quadratic():
    x, U, A, B = make_problem_tensors(B=2, K=4, L=8, D=5)
    w = torch.rand(2, 4, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    for order in (1, 2):
        problem = MixingProblem(x, U, A, B, alpha_bar=0.4, prediction_type="epsilon", overlap=4, lam=0.7,
                                junction_weight=1.3, junction_order=order, stitching="crossfade")
        x0 = problem.x0(w)
        direct = torch.zeros(2, dtype=torch.float64)
        for k in range(3):
            tail, head = x0[:, k, 4:], x0[:, k + 1, :4]
            terms = [(tail.diff(dim=1) - head.diff(dim=1)).flatten(1)]
            if order == 2:
                terms.append((tail.diff(dim=1).diff(dim=1) - head.diff(dim=1).diff(dim=1)).flatten(1))
            direct += torch.cat(terms, 1).pow(2).mean(1)
        torch.testing.assert_close(problem.junction_cost(w), direct)
        plain = MixingProblem(x, U, A, B, alpha_bar=0.4, prediction_type="epsilon", overlap=4, lam=0.7)
        torch.testing.assert_close(problem.objective(w), plain.objective(w) + 1.3 * direct)
        Q, q, c = problem.quadratic()
        quadratic = torch.einsum("bi,bij,bj->b", w, Q, w) + 2 * (q * w).sum(-1) + c
        torch.testing.assert_close(quadratic, problem.objective(w))
        torch.testing.assert_close(problem.evaluate(w)[2], problem.objective(w))
        assert (Q.triu(2) == 0).all()  # still tridiagonal: the exact solver stays exact


def crossfade_hand_loop(model, sched, weights, K, B, steps, seed, s=2.0):
    """DDIM (eta 1) by hand with fixed weights: predictions cross-faded (raised cosine), noise and state copied."""
    g = torch.Generator().manual_seed(seed)
    hop = L - OV
    ramp = torch.tensor([(1 - math.cos(math.pi * (i + 1) / (OV + 1))) / 2 for i in range(OV)])[:, None]
    x = torch.randn((B, K, L, D), generator=g)
    for k in range(K - 1):
        x[:, k + 1, :OV] = x[:, k, hop:]
    sched.set_timesteps(steps)
    for t in sched.timesteps:
        pred = torch.empty_like(x)
        for k in range(K):
            xk, tt = x[:, k], t.expand(B)
            U, A, T = model(xk, tt, NULL.expand(B)), model(xk, tt, SRC.expand(B)), model(xk, tt, TGT.expand(B))
            pred[:, k] = U + s * ((1 - weights[k]) * (A - U) + weights[k] * (T - U))
        for k in range(K - 1):  # OV = L / 2: each shared frame is held by exactly two segments
            blend = (1 - ramp) * pred[:, k, hop:] + ramp * pred[:, k + 1, :OV]
            pred[:, k, hop:], pred[:, k + 1, :OV] = blend, blend
        noise = torch.randn((B, K, L, D), generator=g)
        for k in range(K - 1):
            noise[:, k + 1, :OV] = noise[:, k, hop:]
        x = sched.step(pred, t, x, eta=1.0, variance_noise=noise).prev_sample
        for k in range(K - 1):
            x[:, k + 1, :OV] = x[:, k, hop:]
    return x


@pytest.mark.parametrize("where", ["guidance", "sampler"])
def test_fixed_weights_and_crossfade_equal_a_hand_written_loop(where):
    from diffusers import DDIMScheduler

    sched = DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="sample", clip_sample=False)
    model = gaussian_model(sched, L, D)
    if where == "guidance":
        sampler, guidance = LongRangeSampler(model, sched, segment_length=L, overlap=OV), ScheduleGuidance(
            "linear", stitching="crossfade")
    else:
        sampler = LongRangeSampler(model, sched, segment_length=L, overlap=OV, stitching="crossfade")
        guidance = ScheduleGuidance("linear")
    result = sampler.sample(SRC, TGT, NULL, num_segments=4, batch_size=2, feature_dim=D, guidance=guidance,
                            num_inference_steps=8, eta=1.0, generator=torch.Generator().manual_seed(0),
                            progress=False)
    expected = crossfade_hand_loop(model, DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="sample",
                                                        clip_sample=False), torch.linspace(0, 1, 4), 4, 2, 8, 0)
    torch.testing.assert_close(result.segments, expected, rtol=1e-5, atol=1e-5)


def edge_long_ddim(model, K, B, seed, steps=50, w=2.0):
    """EDGE's long-form DDIM written from its description: per-window predictions (not stitched), x0 clamped to
    [-1, 1], eps re-derived from it, eta 1, the ramp ``min(w, 2w i / (N - 1))``, then the state's heads overwritten
    by the previous window's tail after every update; the last update (to x0) is not stitched."""
    sched = edge_scheduler()
    abar = sched.alphas_cumprod.double()
    times = torch.linspace(-1, 999, steps + 1).int().flip(0)
    g = torch.Generator().manual_seed(seed)
    x = torch.randn((B, K, L, D), generator=g, dtype=torch.float64)
    x[:, 1:, :OV] = x[:, :-1, L - OV:].clone()
    for i in range(steps):
        t, t_next = int(times[i]), int(times[i + 1])
        s = min(w, 2 * w * i / (steps - 1))
        a = abar[t]
        xs = x.flatten(0, 1)
        tt = torch.full((xs.shape[0],), t)
        U = model(xs, tt, NULL.expand(xs.shape[0])).reshape(x.shape)
        A = model(xs, tt, SRC.expand(xs.shape[0])).reshape(x.shape)
        x0 = (U + s * (A - U)).clamp(-1, 1)
        eps = (x / a.sqrt() - x0) / (1 / a - 1).sqrt()
        noise = torch.randn(x.shape, generator=g, dtype=torch.float64)
        if t_next < 0:
            return x0
        a_next = abar[t_next]
        sigma = ((1 - a / a_next) * (1 - a_next) / (1 - a)).abs().sqrt() * 1.0
        c = (1 - a_next - sigma**2).sqrt()
        x = x0 * a_next.sqrt() + c * eps + sigma * noise
        x[:, 1:, :OV] = x[:, :-1, L - OV:].clone()
    return x


def test_copy_reproduces_edge_long_form_sampling():
    """Same noise draws, same numbers (to the float32 rounding of diffusers' step): every frame EDGE keeps from one
    window is equal; EDGE's last step leaves the
    heads of windows 2..K unstitched (its assembly cross-fades them), where copy takes the previous window's tail."""
    sched = edge_scheduler()
    model = gaussian_model(sched, L, D)
    preset = edge_preset(model, segment_length=L, root_channels=(), stitching="copy")
    result = preset.sampler.sample(SRC, SRC, NULL, num_segments=3, batch_size=2, feature_dim=D,
                                   guidance=ScheduleGuidance("linear", guidance_scale=preset.guidance_scale,
                                                             stitching=preset.stitching),
                                   num_inference_steps=preset.num_inference_steps, eta=preset.eta,
                                   generator=torch.Generator().manual_seed(4), progress=False, dtype=torch.float64)
    reference = edge_long_ddim(model, 3, 2, seed=4)
    torch.testing.assert_close(result.segments[:, 0], reference[:, 0], rtol=0, atol=2e-6)
    torch.testing.assert_close(result.segments[:, :, L - OV:], reference[:, :, L - OV:], rtol=0, atol=2e-6)
    assert not torch.allclose(reference[:, 1:, :OV], reference[:, :-1, L - OV:])  # EDGE's unstitched last step


def test_edge_preset_defaults_to_crossfade():
    sched = edge_scheduler()
    preset = edge_preset(gaussian_model(sched, L, D), segment_length=L, root_channels=())
    assert preset.stitching == "crossfade" and preset.blend_window == "cosine"


def test_bad_stitching_inputs_name_the_choices():
    with pytest.raises(ValueError, match=r"`stitching` must be one of \('copy', 'average', 'crossfade'\)"):
        ControlEnergyGuidance(stitching="blend")
    with pytest.raises(ValueError, match=r"`blend_window` must be one of \('cosine', 'linear'\), got 'hann'"):
        ScheduleGuidance("sine", stitching="crossfade", blend_window="hann")
    with pytest.raises(ValueError, match=r"`stitching` must be one of"):
        LongRangeSampler(lambda x, t, c: x, edge_scheduler(), segment_length=L, overlap=OV, stitching="fade")
    with pytest.raises(ValueError, match=r"`junction_order` must be one of \(1, 2\)"):
        ControlEnergyGuidance(junction_order=3)
    x, U, A, B = make_problem_tensors(B=1, K=3, L=8, D=2)
    with pytest.raises(ValueError, match=r"needs overlap > 2 frames .* got overlap 2"):
        MixingProblem(x, U, A, B, alpha_bar=0.5, overlap=2, junction_weight=1.0, junction_order=2)
    with pytest.raises(ValueError, match="`junction_weight` must be a finite number >= 0"):
        MixingProblem(x, U, A, B, alpha_bar=0.5, overlap=2, junction_weight=-1.0)


def test_guider_config_round_trips_the_stitching(tmp_path):
    guidance = ControlEnergyGuidance(stitching="crossfade", blend_window="linear", junction_weight=0.5)
    guidance.save_pretrained(tmp_path)
    loaded = ControlEnergyGuidance.from_pretrained(tmp_path)
    assert (loaded.config.stitching, loaded.config.blend_window, loaded.config.junction_weight) == (
        "crossfade", "linear", 0.5)


def test_new_keeps_every_setting_given_positionally_or_not():
    def ease(u):
        return u * u

    for guidance in (ScheduleGuidance("linear", stitching="crossfade"), ScheduleGuidance(ease),
                     ControlEnergyGuidance(3.0, 10.0, solver="adam")):
        copy = guidance.new(blend_window="linear")
        assert copy.config.blend_window == "linear"
        for key, value in guidance.config.items():
            if not key.startswith("_") and key != "blend_window":
                assert copy.config[key] == value, key
    assert ScheduleGuidance("linear").new()._schedule is not ScheduleGuidance("sine")._schedule
    assert ScheduleGuidance(ease).new()._schedule is ease
