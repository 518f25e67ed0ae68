import json
import logging

import pytest
import torch

from dpa_guidance import (
    ControlEnergyGuidance,
    ScheduleGuidance,
    cosine_schedule,
    linear_schedule,
    sigmoid_schedule,
    sine_schedule,
    step_schedule,
)
from dpa_guidance.schedules import SCHEDULES, get_schedule, guidance_scale_at, register_guidance_scale

register_guidance_scale("half_ramp", lambda step, num_steps: step / max(num_steps - 1, 1))


def test_config_round_trip(tmp_path):
    g = ControlEnergyGuidance(lam=3.0, solver="adam", trust_region=None, energy_weighting="kl", warm_start=True,
                              guidance_scale="half_ramp", bounds=(0.0, 0.9), stitching="average")
    g.save_pretrained(tmp_path / "g")
    loaded = ControlEnergyGuidance.from_pretrained(tmp_path / "g")
    public = lambda c: {k: list(v) if isinstance(v, tuple) else v for k, v in c.items() if not k.startswith("_")}  # noqa: E731
    assert public(loaded.config) == public(g.config)
    assert json.loads((tmp_path / "g" / "guider_config.json").read_text())["lam"] == 3.0
    assert g.new(lam=0.5).config.lam == 0.5 and g.new(lam=0.5).config.solver == "adam"
    s = ScheduleGuidance(sine_schedule, guidance_scale=1.5)
    assert s.config.schedule == "sine"
    s.save_pretrained(tmp_path / "s")
    assert ScheduleGuidance.from_pretrained(tmp_path / "s").config.schedule == "sine"


def test_custom_schedule_runs_but_is_not_saved(tmp_path):
    s = ScheduleGuidance(lambda u: u**2)
    torch.testing.assert_close(s.weights(5), torch.linspace(0, 1, 5) ** 2)
    assert "custom:" in repr(s)
    with pytest.raises(ValueError, match="cannot be saved"):
        s.save_pretrained(tmp_path / "s")


def test_experimental_warning_is_silenced(caplog):
    with caplog.at_level(logging.WARNING):
        ControlEnergyGuidance()
        ScheduleGuidance()
    assert "experimental" not in caplog.text


@pytest.mark.parametrize("fn", [linear_schedule, sigmoid_schedule, sine_schedule, cosine_schedule, step_schedule])
def test_schedules_go_from_source_to_target_monotonically(fn):
    u = torch.linspace(0, 1, 101, dtype=torch.float64)
    w = fn(u)
    assert abs(w[0]) < 1e-12 and abs(w[-1] - 1) < 1e-12
    assert (w.diff() >= 0).all() and (w >= 0).all() and (w <= 1 + 1e-12).all()


@pytest.mark.parametrize("name", sorted(SCHEDULES))
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_named_schedules_end_exactly_at_0_and_1_so_the_pinned_ends_need_one_prediction(name, dtype):
    guidance = ScheduleGuidance(name)
    for K in (2, 6, 7, 24):
        w = guidance.weights(K, dtype=dtype)
        assert w[0].item() == 0.0 and w[-1].item() == 1.0, (name, K, w[[0, -1]].tolist())
        need_source, need_target = guidance.required_predictions(K)
        assert not need_target[0] and not need_source[-1]
        one_call = ((w == 0) | (w == 1)).to(torch.int64)  # a weight of 0 or 1 needs one prediction, others two
        assert int(need_source.sum() + need_target.sum()) == int((2 - one_call).sum())


def test_named_schedules_and_guidance_scales():
    assert get_schedule("sine") is sine_schedule
    with pytest.raises(ValueError, match="linear"):
        get_schedule("quadratic")
    ramp = [guidance_scale_at("half_ramp", i, 50) for i in range(50)]  # registered above, by name in configs
    assert ramp[0] == 0.0 and ramp[-1] == 1.0 and ramp[7] == pytest.approx(7 / 49)
    assert guidance_scale_at(3.0, 7, 50) == 3.0
    with pytest.raises(ValueError, match="half_ramp.*register_guidance_scale"):
        ControlEnergyGuidance(guidance_scale="ramp")
    with pytest.raises(ValueError, match="energy_weighting"):
        ControlEnergyGuidance(energy_weighting="snr")
    with pytest.raises(ValueError, match="init"):
        ControlEnergyGuidance(init="zeros")


def test_required_predictions_follow_the_pins():
    src, tgt = ControlEnergyGuidance().required_predictions(4)
    assert src.tolist() == [True, True, True, False] and tgt.tolist() == [False, True, True, True]
    src, tgt = ControlEnergyGuidance(pin_weight=10.0).required_predictions(4)
    assert src.all() and tgt.all()
