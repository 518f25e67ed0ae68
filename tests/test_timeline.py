"""Timelines through more than two domains: per-segment pairs, interior pins, per-interval init and schedules."""

import pytest
import torch
from conftest import gaussian_model
from diffusers import DDIMScheduler

from dpa_guidance import ControlEnergyGuidance, LongRangeSampler, ScheduleGuidance, segment_conditions
from dpa_guidance.schedules import SCHEDULES
from dpa_guidance.testing import NULL_CLASS
from dpa_guidance.timeline import segment_intervals, segment_positions, timeline_pins

L, OV, D, K = 12, 4, 3, 7
C0, C1, C2, NULL = torch.tensor(0), torch.tensor(1), torch.tensor(2), torch.tensor(NULL_CLASS)
TIMELINE = [(C0, 0), (C1, 3), (C2, 6)]
PINS = {0: 0.0, 3: 0.0, 6: 1.0}
POSITIONS = torch.tensor([0, 1 / 3, 2 / 3, 0, 1 / 3, 2 / 3, 1])


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    pass


def scheduler():
    return DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="sample", clip_sample=False)


def run(guidance, B=2, steps=6, eta=0.0, seed=0, model=None, **conditions):
    sched = scheduler()
    model = gaussian_model(sched, L, D) if model is None else model
    sampler = LongRangeSampler(model, sched, segment_length=L, overlap=OV)
    conditions = conditions or {"timeline": TIMELINE}
    return sampler.sample(null=NULL, num_segments=conditions.pop("num_segments", K), batch_size=B, feature_dim=D,
                          guidance=guidance, num_inference_steps=steps, eta=eta, progress=False,
                          generator=torch.Generator().manual_seed(seed), **conditions)


def test_pins_intervals_and_positions():
    assert timeline_pins((0, 3, 6), K) == PINS == timeline_pins((0, 3, -1), K)
    assert segment_intervals((0, 3, 6), K).tolist() == [0, 0, 0, 1, 1, 1, 1]
    torch.testing.assert_close(segment_positions(PINS, K), POSITIONS)
    for n in range(2, 40):  # the default pins give the plain ramp, bit for bit
        for dtype in (torch.float32, torch.float64):
            assert torch.equal(segment_positions(None, n, dtype=dtype), torch.linspace(0, 1, n, dtype=dtype))
    conds = segment_conditions(NULL, K, timeline=TIMELINE)
    assert conds.source.tolist() == [0, 0, 0, 1, 1, 1, 1] and conds.target.tolist() == [1, 1, 1, 2, 2, 2, 2]
    assert conds.null.tolist() == [NULL_CLASS] * K and conds.pins == PINS


def test_per_segment_waypoint_conditions_keep_each_segments_entry():
    per_segment = [(torch.arange(K) + 10 * j, s) for j, s in enumerate((0, 3, 6))]  # (K,) conditions
    conds = segment_conditions(NULL, K, timeline=per_segment)
    assert conds.source.tolist() == [0, 1, 2, 13, 14, 15, 16]
    assert conds.target.tolist() == [10, 11, 12, 23, 24, 25, 26]


@pytest.mark.parametrize("guidance", [ControlEnergyGuidance(), ControlEnergyGuidance(solver="adam")],
                         ids=["exact", "adam"])
def test_waypoint_segments_are_pinned_and_sit_in_their_class(guidance):
    result = run(guidance, B=4, steps=12)
    w = result.weights  # (steps, B, K)
    assert (w[..., [0, 3]] == 0).all() and (w[..., 6] == 1).all()
    free = [1, 2, 4, 5]
    assert ((w[..., free] - POSITIONS[free]).abs() <= 0.2 + 1e-6).all()  # trust region around the ramp
    means = gaussian_model(scheduler(), L, D).means[:, 0].float()  # (classes, D)
    seg_means = result.segments.mean(dim=(0, 2))  # (K, D)
    nearest = torch.cdist(seg_means, means).argmin(-1)
    assert nearest[[0, 3, 6]].tolist() == [0, 1, 2]
    for k in range(K - 1):
        assert torch.equal(result.segments[:, k + 1, :OV], result.segments[:, k, L - OV:])


@pytest.mark.parametrize("guidance", [ControlEnergyGuidance(), ControlEnergyGuidance(solver="adam"),
                                      ScheduleGuidance("sine")], ids=["exact", "adam", "sine"])
def test_two_waypoints_are_bit_identical_to_source_and_target(guidance):
    pair = run(guidance, eta=1.0, source=C0, target=C2, num_segments=4)
    for last in (3, -1):
        timeline = run(guidance, eta=1.0, timeline=[(C0, 0), (C2, last)], num_segments=4)
        for key in ("segments", "weights", "energy", "overlap_cost", "objective"):
            assert torch.equal(getattr(timeline, key), getattr(pair, key)), key


@pytest.mark.parametrize("init, expected", [("ramp", POSITIONS), ("constant", [0, 0.5, 0.5, 0, 0.5, 0.5, 1])])
def test_initial_weights_run_per_interval_and_hold_the_pins(init, expected):
    expected = torch.as_tensor(expected, dtype=torch.float32)
    guidance = ControlEnergyGuidance(init=init)
    guidance.disable()  # a disabled guider keeps the initial weights
    w = run(guidance, steps=2).weights
    torch.testing.assert_close(w, expected.expand_as(w))
    assert (w[..., [0, 3]] == 0).all() and (w[..., 6] == 1).all()
    uniform = ControlEnergyGuidance(init="uniform")
    uniform.disable()
    w = run(uniform, steps=2).weights
    assert (w[..., [0, 3]] == 0).all() and (w[..., 6] == 1).all() and ((w > 0) & (w < 1)).any()


@pytest.mark.parametrize("name", list(SCHEDULES))
def test_schedules_run_per_interval(name):
    guidance = ScheduleGuidance(name)
    expected = SCHEDULES[name](POSITIONS)
    torch.testing.assert_close(guidance.weights(K, pins=PINS), expected)
    w = run(guidance, steps=2).weights
    torch.testing.assert_close(w, expected.expand_as(w))
    assert (w[..., [0, 3]] == 0).all()
    torch.testing.assert_close(w[..., 6], torch.ones_like(w[..., 6]))


def test_prior_reference_runs_per_interval():
    x = torch.randn(1, K, L, D, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    problem = ControlEnergyGuidance(prior_weight=1.0, reference_schedule="cosine").build_problem(
        x, x, x, x, prediction_type="sample", overlap=OV, guidance_scale=1.0, alpha_bar=0.5, pins=PINS)
    torch.testing.assert_close(problem.w_ref, SCHEDULES["cosine"](POSITIONS.double()))
    assert problem.pins == PINS


class CountingModel:
    def __init__(self, model):
        self.model, self.conds = model, []

    def __call__(self, x, t, cond):
        self.conds.append(cond.clone())
        return self.model(x, t, cond)


@pytest.mark.parametrize("guidance", [ControlEnergyGuidance(), ScheduleGuidance("linear")], ids=["energy", "linear"])
def test_model_calls_follow_the_timeline(guidance):
    counting = CountingModel(gaussian_model(scheduler(), L, D))
    run(guidance, B=1, steps=1, model=counting)
    # uncond for 7 segments; source for all but the last; target for all but the waypoints 0 and 3
    assert counting.conds[0].tolist() == [NULL_CLASS] * 7 + [0, 0, 0, 1, 1, 1] + [1, 1, 2, 2, 2]


@pytest.mark.parametrize("timeline, error, match", [
    ([(C0, 0)], ValueError, "at least 2 waypoints"),
    ([(C0, 0), (C1, 3), (C1, 3), (C2, 6)], ValueError, "strictly increasing"),
    ([(C0, 0), (C1, 4), (C2, 2), (C2, 6)], ValueError, "strictly increasing"),
    ([(C0, 1), (C2, 6)], ValueError, "first waypoint .* segment 0, got 1"),
    ([(C0, 0), (C2, 5)], ValueError, "last waypoint .* segment 6 .*got 5"),
    ([(C0, 0), (C2, 7)], ValueError, r"timeline\[1\]. segment index 7 is out of range for 7 segments"),
    ([(C0, 0), (C2, -2)], ValueError, "out of range"),
    ([(C0, 0), (C2, 6.0)], TypeError, "must be an int"),
    ([(C0, 0, 1), (C2, 6)], ValueError, r"timeline\[0\]. must be a \(condition, segment_index\) pair"),
    ([(torch.zeros(2), 0), (C2, 6)], ValueError, "share one shape"),
])
def test_bad_timelines_are_refused(timeline, error, match):
    with pytest.raises(error, match=match):
        segment_conditions(NULL, K, timeline=timeline)


def test_the_sampler_refuses_ambiguous_conditions():
    with pytest.raises(ValueError, match="not both"):
        run(None, source=C0, timeline=TIMELINE)
    with pytest.raises(ValueError, match="pass `source` and `target`, or a `timeline`"):
        run(None, source=C0)
    with pytest.raises(ValueError, match="strictly increasing"):
        run(None, timeline=[(C0, 0), (C1, 3), (C2, 3)])
    with pytest.raises(ValueError, match="`null`"):
        LongRangeSampler(gaussian_model(scheduler(), L, D), scheduler(), segment_length=L, overlap=OV).sample(
            timeline=TIMELINE, num_segments=K)


def on_segments(model, x, t, cond):
    """Call a (N, L, D) model on (B, K, L, D) segments with per-segment conditions (K,)."""
    B = x.shape[0]
    return model(x.flatten(0, 1), t.expand(B * K), cond.expand(B, K).flatten()).reshape(x.shape)


def test_guider_loop_with_timeline_pins_equals_the_sampler():
    result = run(ControlEnergyGuidance(), steps=5)
    sched = scheduler()
    model = gaussian_model(sched, L, D)
    conds = segment_conditions(NULL, K, timeline=TIMELINE)
    guider = ControlEnergyGuidance()
    guider.set_scheduler(sched)
    guider.set_layout(K, L, OV, pins=conds.pins)
    sched.set_timesteps(5)
    x = guider.stitch(torch.randn((2, K, L, D), generator=torch.Generator().manual_seed(0)))
    for i, t in enumerate(sched.timesteps):
        guider.set_state(i, 5, t, latents=x)
        batches = guider.prepare_inputs({"class_labels": (conds.source, conds.target, conds.null)})
        for batch in batches:
            batch.noise_pred = on_segments(model, x, t, batch.class_labels)
        out = guider(batches)
        x = guider.stitch(sched.step(out.pred, t, out.sample).prev_sample)
    torch.testing.assert_close(x, result.segments)
    torch.testing.assert_close(guider.records()["weights"], result.weights)
    assert guider.get_state()["layout"].pins == PINS
    with pytest.raises(ValueError, match="must pin the first and the last segment"):
        guider.set_layout(K, L, OV, pins={0: 0.0, 3: 0.0})
