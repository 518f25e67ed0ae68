"""Streaming: window after window, committed segments joined exactly, global weights, constant cost per segment."""

import pytest
import torch
from conftest import gaussian_model
from diffusers import DDIMScheduler

from dpa_guidance import ControlEnergyGuidance, LongRangeSampler, ScheduleGuidance, assemble_segments
from dpa_guidance.testing import NULL_CLASS
from dpa_guidance.timeline import segment_conditions, window_conditions

L, OV, D = 12, 4, 3
SRC, TGT, NULL = torch.tensor(0), torch.tensor(1), torch.tensor(NULL_CLASS)


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    pass


class CountingModel:
    def __init__(self, model):
        self.model, self.calls, self.largest = model, 0, 0

    def __call__(self, x, t, cond):
        self.calls += 1
        self.largest = max(self.largest, x.shape[0])
        return self.model(x, t, cond)


def make_sampler():
    sched = DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="sample", clip_sample=False)
    return LongRangeSampler(CountingModel(gaussian_model(sched, L, D)), sched, segment_length=L, overlap=OV)


def stream(sampler, K=7, W=3, C=1, B=2, steps=4, seed=0, guidance=None, **conditions):
    conditions = conditions or {"source": SRC, "target": TGT}
    return list(sampler.stream(null=NULL, num_segments=K, window_segments=W, commit_segments=C, batch_size=B,
                               feature_dim=D, guidance=ControlEnergyGuidance() if guidance is None else guidance,
                               num_inference_steps=steps, eta=1.0, generator=torch.Generator().manual_seed(seed),
                               progress=False, **conditions))


@pytest.mark.parametrize("K, W, C", [(7, 3, 1), (7, 3, 2), (6, 4, 3), (2, 2, 1)])
def test_every_segment_comes_once_in_order_and_joins_the_previous_exactly(K, W, C):
    segments = stream(make_sampler(), K=K, W=W, C=C)
    assert [s.index for s in segments] == list(range(K))
    for previous, current in zip(segments, segments[1:]):
        assert torch.equal(current.segment[:, :OV], previous.segment[:, L - OV:])
    stacked = torch.stack([s.segment for s in segments], dim=1)
    assert assemble_segments(stacked, OV).shape == (2, L + (K - 1) * (L - OV), D)
    assert all(s.weights.shape == (4, 2) for s in segments)


def test_seeds_reproduce_the_stream():
    a, b, c = (stream(make_sampler(), seed=seed) for seed in (0, 0, 1))
    assert all(torch.equal(x.segment, y.segment) and torch.equal(x.weights, y.weights) for x, y in zip(a, b))
    assert not torch.equal(a[-1].segment, c[-1].segment)


def test_a_window_of_every_segment_is_sample():
    sampler = make_sampler()
    streamed = stream(sampler, K=4, W=4)
    sampled = sampler.sample(SRC, TGT, NULL, num_segments=4, batch_size=2, feature_dim=D,
                             guidance=ControlEnergyGuidance(), num_inference_steps=4, eta=1.0,
                             generator=torch.Generator().manual_seed(0), progress=False)
    assert torch.equal(torch.stack([s.segment for s in streamed], dim=1), sampled.segments)
    assert torch.equal(torch.stack([s.weights for s in streamed], dim=-1), sampled.weights)


def test_weights_follow_the_global_layout():
    K = 9
    linear = stream(make_sampler(), K=K, W=3, guidance=ScheduleGuidance("linear"))
    for s in linear:  # every segment keeps its global ramp position, in whatever window it was made
        torch.testing.assert_close(s.weights, torch.full((4, 2), s.index / (K - 1)))
    mdpa = stream(make_sampler(), K=K, W=3, B=8, steps=10)
    assert (mdpa[0].weights == 0).all() and (mdpa[-1].weights == 1).all()  # the global pins
    for s in mdpa[1:-1]:  # M-DPA's trust region (0.2) around each segment's global ramp position
        assert ((s.weights - s.index / (K - 1)).abs() <= 0.2 + 1e-6).all()
    model = make_sampler().model_fn.model
    first, last = mdpa[0].segment.mean(dim=(0, 1)), mdpa[-1].segment.mean(dim=(0, 1))
    assert (first - model.means[0, 0]).norm() < (first - model.means[1, 0]).norm()
    assert (last - model.means[1, 0]).norm() < (last - model.means[0, 0]).norm()


def test_timeline_waypoints_are_pinned_where_they_fall():
    K = 7
    timeline = [(torch.tensor(0), 0), (torch.tensor(1), 3), (torch.tensor(2), 6)]
    segments = stream(make_sampler(), K=K, W=3, guidance=ScheduleGuidance("linear"), timeline=timeline)
    expected = [0.0, 1 / 3, 2 / 3, 0.0, 1 / 3, 2 / 3, 1.0]
    for s in segments:
        torch.testing.assert_close(s.weights, torch.full((4, 2), expected[s.index]))


def test_a_window_takes_its_slice_of_the_global_layout():
    timeline = [(torch.tensor(0), 0), (torch.tensor(1), 3), (torch.tensor(2), 6)]
    window = window_conditions(segment_conditions(NULL, 7, timeline=timeline), start=2, size=3)
    assert window.pins == {1: 0.0}  # the waypoint at segment 3
    assert window.source.tolist() == [0, 1, 1] and window.target.tolist() == [1, 2, 2]
    assert window_conditions(segment_conditions(NULL, 7, SRC, TGT), 2, 3).pins == {}
    with pytest.raises(ValueError, match="within the 7 segments"):
        window_conditions(segment_conditions(NULL, 7, SRC, TGT), 5, 3)
    x = torch.zeros(1, 3, L, D)
    positions = torch.tensor([0.2, 0.4, 0.6], dtype=torch.float64)
    prior = ControlEnergyGuidance(prior_weight=1.0, reference_schedule="linear")
    problem = prior.build_problem(x, x, x, x, prediction_type="sample", overlap=OV, guidance_scale=2.0,
                                  alpha_bar=0.5, pins={}, positions=positions)
    torch.testing.assert_close(problem.w_ref, positions)  # the prior's reference at the global positions
    torch.testing.assert_close(prior.init_weights(2, 3, pins={}, positions=positions, dtype=torch.float64),
                               positions.expand(2, 3))


def test_cost_per_segment_does_not_grow_with_the_sequence():
    calls, largest = {}, {}
    for K in (6, 12):
        sampler = make_sampler()
        stream(sampler, K=K, W=3, steps=2)
        calls[K], largest[K] = sampler.model_fn.calls, sampler.model_fn.largest
    assert largest[6] == largest[12] == 2 * 3 * 3  # one window without pins: B * 3W segments
    assert calls[6] == 2 * (6 - 3 + 1) and calls[12] == 2 * (12 - 3 + 1)  # one window per committed segment


def test_bad_stream_arguments_are_refused():
    sampler = make_sampler()
    with pytest.raises(ValueError, match="window_segments"):
        stream(sampler, W=1)
    with pytest.raises(ValueError, match="commit_segments"):
        stream(sampler, W=3, C=3)
    with pytest.raises(ValueError, match="commit_segments"):
        stream(sampler, W=3, C=0)
    with pytest.raises(ValueError, match="num_segments"):
        stream(sampler, K=1)
    with pytest.raises(TypeError, match="guidance"):
        sampler.stream(SRC, TGT, NULL, num_segments=4, guidance="mdpa")  # refused at the call, not at first use


def test_the_default_commit_keeps_one_segment_of_look_ahead():
    from dpa_guidance.sampling import default_commit

    assert [default_commit(w) for w in (2, 3, 4, 8)] == [1, 2, 3, 7]
    calls = {}
    for C in (None, 2, 1):
        sampler = make_sampler()
        segments = list(sampler.stream(SRC, TGT, NULL, num_segments=7, window_segments=3, commit_segments=C,
                                       feature_dim=D, num_inference_steps=2, generator=torch.Generator().manual_seed(0),
                                       progress=False))
        assert [s.index for s in segments] == list(range(7))
        calls[C] = sampler.model_fn.calls
    assert calls[None] == calls[2] == 2 * 3  # windows at segments 0, 2 and 4 (the last commits 4, 5, 6)
    assert calls[1] == 2 * 5  # windows at 0, 1, 2, 3, 4: every segment but the last two denoised 3 times


def test_a_smaller_commit_is_the_same_stream_only_where_the_windows_agree():
    first = stream(make_sampler(), K=7, W=3, C=2)
    again = stream(make_sampler(), K=7, W=3, C=2)
    other = stream(make_sampler(), K=7, W=3, C=1)
    assert all(torch.equal(a.segment, b.segment) for a, b in zip(first, again))
    assert torch.equal(first[0].segment, other[0].segment)  # the same first window, whatever C commits
    assert not torch.equal(first[2].segment, other[2].segment)  # segment 2: a new window with C = 1
