"""The realism add-ons' names, and weak twins and critics for another model refused naming the difference."""

import pytest
from test_edge_export import make_tiny_model_dir

from dpa_edge.generation.motion_critic import MotionCritic, model_sha256
from dpa_edge.generation.realism import REALISM_ADDONS, check_weak_twin, load_critic, parse_realism
from dpa_edge.io.readers import MotionFileError
from dpa_edge.model.pretrained import load_pretrained


def test_realism_names_parse_and_unknown_ones_are_refused_listing_the_valid():
    assert parse_realism("none") == ()
    assert parse_realism("all") == REALISM_ADDONS
    assert parse_realism("contacts, weak") == ("weak", "contacts")
    for bad in ("weak,critc", "", "all,weak"):
        with pytest.raises(ValueError, match="the valid ones are weak, critic, interval, contacts"):
            parse_realism(bad)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    base = tmp_path_factory.mktemp("models")
    return {name: make_tiny_model_dir(base / name, seq_len=length) for name, length in
            (("model", 12), ("twin", 12), ("long", 16))}


def test_a_weak_twin_of_another_kind_is_refused_naming_the_difference(models):
    model = load_pretrained(models["model"])
    check_weak_twin(model, load_pretrained(models["twin"]))  # same data, classes, window: accepted
    with pytest.raises(ValueError, match="its seq_len is 16, the model's 12"):
        check_weak_twin(model, load_pretrained(models["long"]))
    other = load_pretrained(models["twin"])
    object.__setattr__(other, "classes", other.classes[::-1])
    with pytest.raises(ValueError, match="its classes .* are not the model's"):
        check_weak_twin(model, other)


def test_a_critic_for_another_model_or_unreadable_is_refused_naming_the_file(models, tmp_path):
    model = load_pretrained(models["model"])
    nfeats = model.model.config.nfeats
    good = tmp_path / "good"
    MotionCritic(nfeats=nfeats, window=12, hidden=4, model_sha256=model_sha256(models["model"]),
                 classes=model.classes).save_pretrained(good)
    assert isinstance(load_critic(good, model), MotionCritic)
    stale = tmp_path / "stale"
    MotionCritic(nfeats=nfeats, window=12, hidden=4, model_sha256="0" * 64,
                 classes=model.classes).save_pretrained(stale)
    with pytest.raises(MotionFileError, match="made for another model: it knows the samples of the model"):
        load_critic(stale, model)
    broken = tmp_path / "broken"
    MotionCritic(nfeats=nfeats, window=12, hidden=4).save_pretrained(broken)
    (broken / "diffusion_pytorch_model.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(MotionFileError, match="broken: cannot be read as a motion critic"):
        load_critic(broken, model)
    with pytest.raises(FileNotFoundError, match="dpa-motion critic --model DIR"):
        load_critic(tmp_path / "missing", model)
