"""Pace (`dpa_guidance.pace`): profiles, the calibrated response and its inverse, the calibrated schedule.

The analytic model. `GaussianClassModel` with two classes draws ``x0 ~ N(mu_c, S)``, ``S = C (x) I_D``. At guidance
scale 1 the fixed-weight mix of the two class predictions is ``(1 - w) E[x0 | x_t, s] + w E[x0 | x_t, t]``, and
both posterior means are ``mu_c + G_t (x_t - alpha mu_c)`` with the same gain ``G_t``, so the mix is the posterior
mean of ``N(mu_w, S)`` with ``mu_w = (1 - w) mu_s + w mu_t``: an exact sampler at fixed w draws ``x ~ N(mu_w, S)``.
The instrument is the Bayes posterior of the target with a prior log-odds ``-b`` (a biased reader, so the response
is lopsided): ``p(t | x) = sigmoid(z)``, ``z = delta^T S^-1 (x - (mu_s + mu_t) / 2) - b``, ``delta = mu_t - mu_s``.
For ``x ~ N(mu_w, S)``, z is Gaussian with mean ``(w - 1/2) d2 - b`` and variance ``d2 = delta^T S^-1 delta``, so
the response is ``p(w) = E[sigmoid(z)]``, computed below by Gauss-Hermite quadrature.
"""

import inspect
import json
import math
import re

import numpy as np
import pytest
import torch
from diffusers import DDIMScheduler

from dpa_guidance import CalibratedGuidance, Calibration, ControlEnergyGuidance, LongRangeSampler, ScheduleGuidance
from dpa_guidance.pace import (
    DEFAULT_PACE_PRIOR_WEIGHT,
    PROFILES,
    CalibratedControlEnergyGuidance,
    CalibratedSchedule,
    check_profile,
    inverse_response,
    isotonic_regression,
    measure_response,
    parse_profile,
    perceived_progress,
    power_profile,
    profile_at,
    progress_profile,
    ramp_profile,
    response_at,
    sample_fixed_weights,
)
from dpa_guidance.schedules import get_schedule, knot_schedule
from dpa_guidance.testing import NULL_CLASS, GaussianClassModel

LENGTH = 12
GRID = tuple(i / 10 for i in range(11))
PAIR = ("source", "target")


class AnalyticPair:
    """Two Gaussian classes, the biased Bayes instrument and its exact response (module docstring)."""

    def __init__(self, scheduler, shift: float = 0.2):
        means = torch.tensor([[0.0, 0.0, 0.0], [0.6, -0.4, 0.0]])
        self.model = GaussianClassModel(means, LENGTH, alphas_cumprod=scheduler.alphas_cumprod)
        self.delta = self.model.means[1] - self.model.means[0]  # (L, D)
        self.precision_delta = torch.linalg.solve(self.model.covariance, self.delta)  # S^-1 delta, per channel
        self.d2 = float((self.delta * self.precision_delta).sum())
        self.bias = shift * self.d2  # the instrument reads w = 1/2 + shift as even odds

    def perceive(self, segments: torch.Tensor) -> torch.Tensor:
        """The instrument: (N, L, D) segments -> p(target | x) (N,)."""
        middle = 0.5 * (self.model.means[0] + self.model.means[1])
        return torch.sigmoid(((segments.double() - middle) * self.precision_delta).sum((1, 2)) - self.bias)

    def response(self, w, power: int = 1) -> np.ndarray:
        """The exact p(w) = E[sigmoid(z)], z ~ N((w - 1/2) d2 - b, d2) (``power=2``: E[sigmoid(z)^2])."""
        nodes, weights = np.polynomial.hermite_e.hermegauss(80)
        mean = (np.asarray(w, dtype=np.float64)[..., None] - 0.5) * self.d2 - self.bias
        return (weights / (1 + np.exp(-(mean + math.sqrt(self.d2) * nodes))) ** power).sum(-1) / weights.sum()

    def progress(self, w) -> np.ndarray:
        """The exact perceived progress r(w) = (p(w) - p(0)) / (p(1) - p(0))."""
        p0, p1 = self.response(0.0), self.response(1.0)
        return (self.response(w) - p0) / (p1 - p0)


@pytest.fixture(scope="module")
def scheduler():
    return DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="sample", clip_sample=False)


@pytest.fixture(scope="module")
def analytic(scheduler):
    return AnalyticPair(scheduler)


def conditions():
    return {"source": torch.tensor(0), "target": torch.tensor(1), "null": torch.tensor(NULL_CLASS), "feature_dim": 3}


# ------------------------------------------------------------------------------------ the inverse response


@pytest.mark.parametrize("profile", ["linear", "ease-in-out", (0.0, 0.05, 0.3, 0.8, 1.0)])
@pytest.mark.parametrize("num_segments", [5, 9])
def test_inverse_response_reproduces_the_profile_on_the_analytic_model(analytic, profile, num_segments):
    grid = tuple(i / 40 for i in range(41))
    calibration = Calibration(grid, {PAIR: analytic.response(grid).tolist()})
    weights = calibration.schedule(*PAIR, profile)(torch.linspace(0, 1, num_segments, dtype=torch.float64))
    tau = progress_profile(profile, num_segments, dtype=torch.float64)
    assert weights[0] == 0 and weights[-1] == 1 and (weights[1:] >= weights[:-1]).all()
    # the model perceives the calibrated weights as the requested progress (up to the grid's interpolation)
    np.testing.assert_allclose(analytic.progress(weights.numpy()), tau.numpy(), atol=2e-3)
    # while the profile's own values, taken as weights, are perceived far from it: the response is lopsided
    if profile == "linear":
        assert np.abs(analytic.progress(tau.numpy()) - tau.numpy()).max() > 0.2


def test_the_inverse_is_exact_on_the_piecewise_linear_response_and_skips_flat_runs():
    grid = (0.0, 0.25, 0.5, 0.75, 1.0)
    progress = perceived_progress([0.1, 0.1, 0.1, 0.6, 0.9])  # read as the source up to w = 0.5
    np.testing.assert_allclose(progress.numpy(), [0, 0, 0, 0.625, 1])
    tau = torch.linspace(0, 1, 101, dtype=torch.float64)
    w = inverse_response(grid, progress, tau)
    np.testing.assert_allclose(response_at(grid, progress, w).numpy(), tau.numpy(), atol=1e-12)
    assert w[0] == 0 and (w[1:] > 0.5).all() and w[-1] == 1  # any progress at all needs more than w = 0.5
    assert torch.isclose(inverse_response(grid, progress, torch.tensor(0.625, dtype=torch.float64)),
                         torch.tensor(0.75, dtype=torch.float64))  # fmt: skip


def test_noisy_responses_are_monotone_ised_by_isotonic_regression():
    np.testing.assert_allclose(isotonic_regression([0.0, 0.3, 0.2, 0.5]).numpy(), [0, 0.25, 0.25, 0.5])
    np.testing.assert_allclose(isotonic_regression([0.0, 0.9, 0.1, 0.2, 1.0]).numpy(), [0, 0.4, 0.4, 0.4, 1])
    values = torch.rand(50, generator=torch.Generator().manual_seed(0)).tolist()
    fitted = isotonic_regression(values)
    assert (fitted[1:] >= fitted[:-1]).all() and math.isclose(float(fitted.sum()), sum(values), rel_tol=1e-12)
    assert isotonic_regression(sorted(values)).tolist() == sorted(values)  # already monotone: unchanged
    progress = perceived_progress([0.02, 0.01, 0.3, 0.2, 0.95])
    assert progress[0] == 0 and progress[-1] == 1 and (progress[1:] >= progress[:-1]).all()


def test_a_response_the_instrument_cannot_tell_apart_is_refused():
    calibration = Calibration((0.0, 0.5, 1.0), {("everyday", "martial"): [0.02, 0.05, 0.08]})
    with pytest.raises(ValueError, match=r"the response of everyday -> martial rises by only 0.060 .* no pace can "
                                         r"be calibrated"):
        calibration.schedule("everyday", "martial")
    with pytest.raises(ValueError, match=r"no response for martial -> everyday; it holds: everyday -> martial"):
        calibration.schedule("martial", "everyday")


# ------------------------------------------------------------------------------------ with a sampler


def test_measured_response_matches_the_derivation(scheduler, analytic):
    sampler = LongRangeSampler(analytic.model, scheduler, segment_length=LENGTH, overlap=0)
    mean, error = measure_response(sampler, analytic.perceive, GRID, 200, guidance_scale=1.0, num_inference_steps=50,
                                   generator=torch.Generator().manual_seed(0), **conditions())  # fmt: skip
    assert mean.shape == error.shape == (len(GRID),) and (error > 0).any()
    expected = analytic.response(GRID)
    # the instrument's spread is heavy-tailed near 0 and 1, so the sampling error is the exact one, not the sample's
    spread = np.sqrt((analytic.response(GRID, power=2) - expected**2) / 200)
    np.testing.assert_array_less(np.abs(mean.numpy() - expected), 4 * spread + 0.005)


def test_a_calibrated_run_meets_the_profile_that_the_plain_weights_miss(scheduler, analytic):
    """Calibrate with the sampler itself, then pace a K-segment run: each segment is perceived at its tau."""
    sampler = LongRangeSampler(analytic.model, scheduler, segment_length=LENGTH, overlap=0)
    sampling = dict(guidance_scale=1.0, num_inference_steps=20, **conditions())
    mean, _ = measure_response(sampler, analytic.perceive, GRID, 256, generator=torch.Generator().manual_seed(0),
                               **sampling)  # fmt: skip
    calibration = Calibration(GRID, {PAIR: mean.tolist()})
    response = calibration.response(*PAIR)
    profile = (0.0, 0.1, 0.5, 0.9, 1.0)
    tau = torch.tensor(profile, dtype=torch.float64)
    wanted = response[0] + tau * (response[-1] - response[0])
    runs = {"calibrated": CalibratedGuidance.from_schedule(calibration.schedule(*PAIR, profile), guidance_scale=1.0),
            "plain": ScheduleGuidance(knot_schedule(profile), guidance_scale=1.0)}  # fmt: skip
    for name, guidance in runs.items():
        segments = sampler.sample(batch_size=256, num_segments=len(profile), guidance=guidance, progress=False,
                                  num_inference_steps=20, generator=torch.Generator().manual_seed(1),
                                  **{k: v for k, v in conditions().items()}).segments  # fmt: skip
        p = analytic.perceive(segments.flatten(0, 1)).reshape(256, len(profile))
        measured, error = p.mean(0), p.std(0) / 16
        miss = (measured - wanted).abs()
        if name == "calibrated":
            assert (miss <= 4 * error + 0.03).all(), (measured, wanted)
        else:
            assert miss.max() > 0.15, (measured, wanted)


def test_sample_fixed_weights_puts_each_weight_on_its_own_single_segment(scheduler, analytic):
    overlapping = LongRangeSampler(analytic.model, scheduler, segment_length=LENGTH, overlap=4)
    with pytest.raises(ValueError, match="single segments need a sampler without overlap"):
        sample_fixed_weights(overlapping, GRID, 2, **conditions())
    sampler = LongRangeSampler(analytic.model, scheduler, segment_length=LENGTH, overlap=0)
    segments = sample_fixed_weights(sampler, (0.0, 1.0), 64, num_inference_steps=10, guidance_scale=1.0,
                                    generator=torch.Generator().manual_seed(0), **conditions())  # fmt: skip
    assert segments.shape == (64, 2, LENGTH, 3)
    means = segments.double().mean((0, 2))  # (2, D): the source's, then the target's
    torch.testing.assert_close(means, analytic.model.means[:, 0], atol=0.1, rtol=0)


# ------------------------------------------------------------------------------------ profiles


def test_named_profiles_and_lists():
    assert set(PROFILES) == {"linear", "ease-in-out"}
    torch.testing.assert_close(progress_profile("linear", 5), torch.linspace(0, 1, 5))
    ease = progress_profile("ease-in-out", 5, dtype=torch.float64)
    torch.testing.assert_close(ease, (1 - torch.cos(math.pi * torch.linspace(0, 1, 5, dtype=torch.float64))) / 2)
    assert progress_profile((0.0, 0.2, 1.0), 5).tolist() == pytest.approx([0, 0.1, 0.2, 0.6, 1])  # between knots
    assert parse_profile("ease-in-out") == "ease-in-out"
    assert parse_profile(" 0, 0.25,1 ") == (0.0, 0.25, 1.0)


@pytest.mark.parametrize("values, message", [
    ([0.0, 0.5, 0.4, 1.0], r"must be non-decreasing, but value 2 \(0.4\) is below value 1 \(0.5\)"),
    ([0.1, 0.5, 1.0], r"must run from 0 \(the source\) to 1 \(the target\), got 0.1 .. 1.0"),
    ([0.0, 0.5, 0.9], r"must run from 0 \(the source\) to 1 \(the target\), got 0.0 .. 0.9"),
    ([0.0, float("nan"), 1.0], "must be finite"),
    ([0.0], "needs at least 2 values"),
])  # fmt: skip
def test_a_bad_profile_is_refused_saying_why(values, message):
    with pytest.raises(ValueError, match=message):
        check_profile(values)
    with pytest.raises(ValueError, match=message):
        CalibratedSchedule(GRID, tuple(i / 10 for i in range(11)), tuple(values))


def test_an_unknown_profile_name_is_refused_listing_the_names():
    with pytest.raises(ValueError, match=r"unknown progress profile 'fast'; choose one of: linear, ease-in-out"):
        progress_profile("fast", 4)
    with pytest.raises(ValueError, match="unknown progress profile 'sigmoid'"):
        parse_profile("sigmoid")
    with pytest.raises(ValueError, match=r"a name \(linear, ease-in-out\) or comma-separated numbers, got '0,a,1'"):
        parse_profile("0,a,1")
    with pytest.raises(ValueError, match=r"build it with dpa_guidance.pace.calibrated_schedule"):
        get_schedule("calibrated")


# ------------------------------------------------------------------------------------ the schedule and guider


def test_the_calibrated_guider_runs_saves_and_copies_its_schedule(tmp_path):
    calibration = Calibration(GRID, {PAIR: [0, 0, 0.01, 0.02, 0.05, 0.2, 0.5, 0.8, 0.9, 0.95, 0.96]})
    pace = calibration.schedule(*PAIR, "ease-in-out")
    guider = CalibratedGuidance.from_schedule(pace, guidance_scale=2.0, lam=10.0, stitching="crossfade")
    expected = pace(torch.linspace(0, 1, 7))
    torch.testing.assert_close(guider.weights(7), expected)
    torch.testing.assert_close(ScheduleGuidance(pace).weights(7), expected)  # a plain ScheduleGuidance runs it too
    assert guider.config.schedule == "calibrated" and guider.pace == pace
    guider.save_pretrained(tmp_path)
    loaded = CalibratedGuidance.from_pretrained(tmp_path)
    copied = guider.new(lam=1.0)
    for other in (loaded, copied):
        torch.testing.assert_close(other.weights(7), expected)
        assert other.config.profile == "ease-in-out" and other.config.stitching == "crossfade"
    assert (loaded.config.lam, copied.config.lam) == (10.0, 1.0)
    source, target = guider.required_predictions(7)
    assert not target[0] and not source[-1] and source[:-1].all() and target[1:].all()  # the pins need one call
    with pytest.raises(ValueError, match="a CalibratedGuidance runs the 'calibrated' schedule, got 'sine'"):
        CalibratedGuidance(schedule="sine")


def test_knot_schedule_is_exact_at_the_knots_and_linear_between():
    schedule = knot_schedule([0.0, 0.6, 0.7, 1.0])
    u = torch.linspace(0, 1, 4)
    assert schedule(u).tolist() == pytest.approx([0.0, 0.6, 0.7, 1.0], abs=1e-7)
    assert schedule(torch.tensor([1 / 6, 0.5])).tolist() == pytest.approx([0.3, 0.65])
    with pytest.raises(ValueError, match="at least 2 finite weights"):
        knot_schedule([0.5])


# ------------------------------------------------------------------------------------ the JSON file


def test_calibration_round_trips_through_its_json(tmp_path):
    calibration = Calibration((0.0, 0.5, 1.0), {("a", "b"): [0.0, 0.25, 0.9], ("b", "a"): [0.1, 0.6, 1.0]},
                              {("a", "b"): [0.0, 0.05, 0.02]}, {"instrument": {"folder": "x"}, "seed": 3})
    path = calibration.save(tmp_path / "calibration.json")
    assert Calibration.load(path) == calibration
    data = json.loads(path.read_text())
    assert data["weights"] == [0.0, 0.5, 1.0] and data["pairs"][0]["target_probability"] == [0.0, 0.25, 0.9]
    assert '"weights": [0.0, 0.5, 1.0]' in path.read_text()  # number lists on one line


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(format="other"), "is not a calibration"),
    (lambda d: d.update(version=99), "has calibration version 99; this dpa-guidance reads version 1"),
    (lambda d: d.pop("weights"), "is incomplete: missing 'weights'"),
    (lambda d: d.update(weights=[0.0, 0.7, 0.9]), "must run from 0 .* to 1"),
    (lambda d: d.update(weights=[0.0, 0.5, 0.5, 1.0]), "grid must increase strictly"),
    (lambda d: d["pairs"][0].update(target_probability=[0.0, 1.5, 1.0]), r"a -> b must be 3 probabilities in \[0, 1\]"),
    (lambda d: d["pairs"][0].update(target_probability=[0.0, 1.0]), r"a -> b must be 3 probabilities"),
    (lambda d: d["pairs"][0].update(target="a"), "must have two different classes, got a -> a"),
    (lambda d: d["pairs"].append(dict(d["pairs"][0])), "listed twice"),
])  # fmt: skip
def test_a_malformed_calibration_file_is_refused_naming_it(tmp_path, edit, message):
    data = Calibration((0.0, 0.5, 1.0), {("a", "b"): [0.0, 0.25, 0.9]}).to_dict()
    edit(data)
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=message) as error:
        Calibration.load(path)
    assert str(path) in str(error.value)


def test_a_file_that_is_not_json_or_missing_is_refused(tmp_path):
    path = tmp_path / "calibration.json"
    path.write_text("{not json")
    with pytest.raises(ValueError, match=r"calibration.json is not valid JSON"):
        Calibration.load(path)
    with pytest.raises(FileNotFoundError, match="no calibration file"):
        Calibration.load(tmp_path / "missing.json")


# ------------------------------------------------------------------------------------ M-DPA at a pace


class _Recorder(CalibratedControlEnergyGuidance):
    """The guider, keeping every step's problem and chosen weights (to check them against the objective)."""

    def choose_weights(self, problem, **kwargs):
        w, info = super().choose_weights(problem, **kwargs)
        self.__dict__.setdefault("steps", []).append((problem, w))
        return w, info


def _paced_run(scheduler, analytic, pace, **options):
    sampler = LongRangeSampler(analytic.model, scheduler, segment_length=LENGTH, overlap=4)
    guidance = _Recorder.from_schedule(pace, guidance_scale=1.0, lam=10.0, stitching="crossfade", **options)
    result = sampler.sample(batch_size=4, num_segments=5, guidance=guidance, num_inference_steps=8, progress=False,
                            generator=torch.Generator().manual_seed(0), **conditions())  # fmt: skip
    return guidance, result


def test_mdpa_at_a_pace_solves_the_objective_with_the_prior_around_the_calibrated_weights(scheduler, analytic):
    grid = tuple(i / 40 for i in range(41))
    pace = Calibration(grid, {PAIR: analytic.response(grid).tolist()}).schedule(*PAIR, power_profile(1.5))
    reference = pace(torch.linspace(0, 1, 5, dtype=torch.float64))
    guidance, result = _paced_run(scheduler, analytic, pace)
    assert guidance.config.prior_weight == DEFAULT_PACE_PRIOR_WEIGHT and guidance.config.init == "reference"
    for problem, w in guidance.steps:
        w = w.to(torch.float64)
        torch.testing.assert_close(problem.w_ref.to(torch.float64).expand_as(w), reference.expand_as(w))
        assert ((w - reference).abs() <= 0.2 + 1e-9).all()  # the trust region is centred on the requested pace
        at_reference = problem.objective(reference.expand_as(w).to(problem.p0.dtype))
        assert (problem.objective(w.to(problem.p0.dtype)) <= at_reference + 1e-9).all()  # exact: no worse than it
    moved = max(float((w.to(torch.float64) - reference).abs().max()) for _, w in guidance.steps)
    assert moved > 0.01  # the objective does trade some of the pace away
    stiff, _ = _paced_run(scheduler, analytic, pace, prior_weight=1e6)  # an overwhelming prior: the pace itself
    for _, w in stiff.steps:
        torch.testing.assert_close(w.to(torch.float64), reference.expand_as(w), atol=1e-4, rtol=0)
    adam, _ = _paced_run(scheduler, analytic, pace, solver="adam", prior_weight=1e6)
    assert all(((w.to(torch.float64) - reference).abs() < 0.02).all() for _, w in adam.steps)


def test_mdpa_at_a_pace_saves_loads_and_copies_its_pace(tmp_path):
    calibration = Calibration(GRID, {PAIR: [0, 0, 0.01, 0.02, 0.05, 0.2, 0.5, 0.8, 0.9, 0.95, 0.96]})
    pace = calibration.schedule(*PAIR, "ease-in-out")
    guider = CalibratedControlEnergyGuidance.from_schedule(pace, lam=10.0, prior_weight=3.0, stitching="crossfade")
    guider.save_pretrained(tmp_path)
    loaded = CalibratedControlEnergyGuidance.from_pretrained(tmp_path)
    copied = guider.new(prior_weight=0.5)
    for other in (loaded, copied):
        assert other.pace == pace and other.config.reference_schedule == "calibrated"
        torch.testing.assert_close(other.init_weights(2, 7, dtype=torch.float64), pace(torch.linspace(
            0, 1, 7, dtype=torch.float64)).expand(2, 7))  # fmt: skip
    assert (loaded.config.prior_weight, copied.config.prior_weight, loaded.config.lam) == (3.0, 0.5, 10.0)
    ramp = guider.new(init="ramp")  # another init: ControlEnergyGuidance's, the prior still the pace's
    torch.testing.assert_close(ramp.init_weights(1, 5, dtype=torch.float64), torch.linspace(0, 1, 5)[None].double())
    with pytest.raises(ValueError, match="reference is the 'calibrated' schedule, got 'sine'"):
        CalibratedControlEnergyGuidance(reference_schedule="sine")
    with pytest.raises(ValueError, match="`init` must be one of"):
        CalibratedControlEnergyGuidance(init="middle")


def test_the_pace_guiders_take_their_parents_whole_argument_lists():
    """The parents' arguments, listed once in guidance.py, are the pace guiders' too: what from_config rebuilds."""
    for guider, parent, own in ((CalibratedGuidance, ScheduleGuidance, {"schedule": "calibrated"}),
                                (CalibratedControlEnergyGuidance, ControlEnergyGuidance,
                                 {"init": "reference", "reference_schedule": "calibrated", "prior_weight": 2.5})):
        parameters = inspect.signature(guider).parameters
        inherited = inspect.signature(parent).parameters
        assert list(parameters)[:3] == ["response_weights", "response_progress", "profile"]
        assert list(parameters)[3:] == list(inherited) and guider._get_init_keys(guider) >= set(inherited)
        changed = {name: p.default for name, p in parameters.items()
                   if name not in inherited or p.default != inherited[name].default}  # fmt: skip
        assert changed == {"response_weights": (0.0, 1.0), "response_progress": (0.0, 1.0), "profile": "linear", **own}
        config = guider(lam=3.0, stitching="crossfade").config
        assert (config.lam, config.stitching, config.junction_order) == (3.0, "crossfade", 1)
        with pytest.raises(TypeError, match=re.escape(f"{guider.__name__}.__init__() got an unexpected keyword")):
            guider(bogus=1)


def test_ramp_profiles_cross_one_half_at_their_centre_with_one_slope():
    u = torch.tensor([0.3, 0.45, 0.5, 0.6, 0.7], dtype=torch.float64)
    for c in (0.3, 0.5, 0.7):
        profile = ramp_profile(c)
        assert profile[0] == 0.0 and profile[-1] == 1.0
        assert float(profile_at(profile, torch.tensor([c], dtype=torch.float64))) == pytest.approx(0.5, abs=0.02)
    # moving the centre shifts the ramp and keeps its slope 1 / (2 h)
    near = profile_at(ramp_profile(0.5, 0.25, 101), u)
    torch.testing.assert_close(near, (0.5 + (u - 0.5) / 0.5).clamp(0, 1), atol=1e-9, rtol=0)
    assert ramp_profile(0.5, 0.25, 5) == pytest.approx((0.0, 0.0, 0.5, 1.0, 1.0))
    early = ramp_profile(0.1, 0.25, 11)  # cut by the start: 0 there, then the ramp's own values
    assert early == pytest.approx((0.0, 0.5, 0.7, 0.9, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match=r"centre must be in \[0, 1\], got 1.2"):
        ramp_profile(1.2)
    with pytest.raises(ValueError, match=r"half-width must be in \(0, 0.5\]"):
        ramp_profile(0.5, 0.0)


def test_power_profiles_cross_one_half_where_they_say():
    for a in (0.5, 1.0, 2.0):
        profile = power_profile(a)
        u = torch.tensor([2 ** (-1 / a)], dtype=torch.float64)
        assert profile[0] == 0.0 and profile[-1] == 1.0
        assert float(profile_at(profile, u)) == pytest.approx(0.5, abs=0.01)
    assert power_profile(1.0, 5) == pytest.approx((0.0, 0.25, 0.5, 0.75, 1.0))
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="exponent must be a finite number > 0"):
            power_profile(bad)
