"""The guiders under diffusers' own configuration conventions, and their range checks.

Adapted from diffusers' ``tests/others/test_config.py`` (``TestConfig``) and
``tests/modular_pipelines/testing_utils/guider.py`` (``ModularGuiderTesterMixin``), written here for
`ControlEnergyGuidance` and `ScheduleGuidance`; each test names the diffusers test it follows.
"""

import json
import logging

import pytest
import torch
from diffusers.modular_pipelines import ComponentSpec

import dpa_edge.generation.preset  # noqa: F401  (registers EDGE's "edge_ramp" guidance scale, which some cases use)
from dpa_guidance import ControlEnergyGuidance, LongRangeSampler, ScheduleGuidance
from dpa_guidance.testing import NULL_CLASS, GaussianClassModel

# Every guider form a user writes: positional and keyword, defaults and not.
FORMS = {
    "schedule positional": lambda: ScheduleGuidance("cosine"),
    "schedule positional scale": lambda: ScheduleGuidance("linear", 3.0),
    "schedule keyword": lambda: ScheduleGuidance(schedule="sigmoid", guidance_scale=1.5, stitching="copy"),
    "schedule default": lambda: ScheduleGuidance(),
    "energy positional": lambda: ControlEnergyGuidance(3.0),
    "energy positional lam": lambda: ControlEnergyGuidance(3.0, 0.25),
    "energy keyword": lambda: ControlEnergyGuidance(guidance_scale="edge_ramp", lam=4.0, trust_region=None,
                                                    solver="adam", stitching="average"),
    "energy default": lambda: ControlEnergyGuidance(),
}


def public(config) -> dict:
    return {key: value for key, value in config.items() if not key.startswith("_")}


@pytest.fixture(autouse=True)
def quiet_component_spec():
    """``ComponentSpec.from_component`` logs that a component was not made by a spec; expected here."""
    logger = logging.getLogger("diffusers.modular_pipelines.modular_pipeline_utils")
    level = logger.level
    logger.setLevel(logging.ERROR)
    yield
    logger.setLevel(level)


# diffusers: TestConfig.test_register_to_config (defaults, private arguments ignored, keyword override, positional)
def test_register_to_config():
    assert ControlEnergyGuidance().config.guidance_scale == 2.0
    assert ControlEnergyGuidance(_name_or_path="somewhere").config.lam == 1.0
    assert ControlEnergyGuidance(lam=6.0).config.lam == 6.0
    positional = ControlEnergyGuidance(1.0, 6.0)
    assert (positional.config.guidance_scale, positional.config.lam) == (1.0, 6.0)
    assert ScheduleGuidance("cosine").config.schedule == "cosine"


@pytest.mark.parametrize("form", FORMS)
def test_from_config_reproduces_the_guider(form):  # the finding; the loading path of test_save_load
    guider = FORMS[form]()
    again = type(guider).from_config(guider.config)
    assert public(again.config) == public(guider.config)
    assert "_use_default_values" not in guider.config


@pytest.mark.parametrize("form", FORMS)
def test_a_component_spec_creates_the_same_guider(form):  # how modular pipelines re-create a guider component
    guider = FORMS[form]()
    created = ComponentSpec.from_component("guider", guider).create()
    assert type(created) is type(guider) and public(created.config) == public(guider.config)


@pytest.mark.parametrize("form", FORMS)
def test_new_reproduces_the_guider(form):
    guider = FORMS[form]()
    assert public(guider.new().config) == public(guider.config)
    assert guider.new(lam=9.0).config.lam == 9.0


# diffusers: TestConfig.test_save_load (save_config, load_config, from_config: the same configuration)
@pytest.mark.parametrize("form", FORMS)
def test_save_load(form, tmp_path):
    guider = FORMS[form]()
    guider.save_config(tmp_path)
    loaded = type(guider).from_config(type(guider).load_config(tmp_path))
    as_json = json.loads(json.dumps(public(guider.config)))  # tuples come back as lists
    assert public(loaded.config) == as_json
    guider.save_pretrained(tmp_path / "pretrained")
    assert public(type(guider).from_pretrained(tmp_path / "pretrained").config) == as_json


# diffusers: TestConfig.test_overwrite_config_on_load (keyword arguments override the loaded configuration)
def test_overwrite_config_on_load(tmp_path):
    ScheduleGuidance("cosine", 3.0).save_pretrained(tmp_path)
    loaded = ScheduleGuidance.from_pretrained(tmp_path, guidance_scale=1.0)
    assert (loaded.config.schedule, loaded.config.guidance_scale) == ("cosine", 1.0)


def sample(guider, seed=0):
    from diffusers import DDIMScheduler

    sched = DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="sample", clip_sample=False)
    model = GaussianClassModel(torch.tensor([[-1.0, 0.5], [1.0, -0.5]]), 8, alphas_cumprod=sched.alphas_cumprod)
    sampler = LongRangeSampler(model, sched, segment_length=8, overlap=3)
    return sampler.sample(torch.tensor(0), torch.tensor(1), torch.tensor(NULL_CLASS), num_segments=4, feature_dim=2,
                          guidance=guider, num_inference_steps=4, progress=False,
                          generator=torch.Generator().manual_seed(seed)).segments


# diffusers: ModularGuiderTesterMixin.test_guider_cfg (guidance at scale 1 and 7.5 give different outputs)
@pytest.mark.parametrize("make", [ControlEnergyGuidance, lambda **kw: ScheduleGuidance("sine", **kw)])
def test_guider_cfg(make):
    plain, guided = sample(make(guidance_scale=1.0)), sample(make(guidance_scale=7.5))
    assert plain.shape == guided.shape
    assert (plain - guided).abs().max() > 1e-2


@pytest.mark.parametrize("form", ["schedule positional", "energy positional lam"])
def test_a_reloaded_guider_samples_the_same(form, tmp_path):
    guider = FORMS[form]()
    guider.save_pretrained(tmp_path)
    assert torch.equal(sample(guider), sample(type(guider).from_pretrained(tmp_path)))


@pytest.mark.parametrize("make,match", [
    (lambda: ControlEnergyGuidance(guidance_scale=-1), r"`guidance_scale` must be a finite number >= 0"),
    (lambda: ScheduleGuidance("sine", float("nan")), r"`guidance_scale` must be a finite number >= 0"),
    (lambda: ControlEnergyGuidance(float("inf")), r"`guidance_scale` must be a finite number >= 0"),
    (lambda: ControlEnergyGuidance("big"), r"`guidance_scale` must be a number or one of \(.*register_guidance_scale"),
    (lambda: ControlEnergyGuidance(lam=-0.5), r"`lam` must be a finite number >= 0"),
    (lambda: ScheduleGuidance("sine", lam=float("nan")), r"`lam` must be a finite number >= 0"),
    (lambda: ControlEnergyGuidance(trust_region=0), r"`trust_region` must be None \(the whole box\) or a finite"),
    (lambda: ControlEnergyGuidance(trust_region=float("inf")), r"`trust_region` must be None"),
    (lambda: ControlEnergyGuidance(trust_region=-0.1), r"`trust_region` must be None"),
    (lambda: ControlEnergyGuidance(stitching="blend"), r"`stitching` must be one of \('copy', 'average', 'crossfade'"),
])
def test_out_of_range_arguments_are_refused_by_name(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_a_guidance_scale_of_another_type_is_refused_by_name():
    with pytest.raises(TypeError, match=r"`guidance_scale` must be a number .* got bool True"):
        ControlEnergyGuidance(guidance_scale=True)
