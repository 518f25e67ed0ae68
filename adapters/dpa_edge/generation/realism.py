"""The realism add-ons of `dpa-motion --realism NAME[,NAME]`: their names, and the checks of a weak twin and a critic.

- ``weak``: guidance away from a weak twin of the model (`dpa_guidance.weak.autoguided`);
- ``critic``: the motion critic's log density ratio (`dpa_edge.generation.motion_critic`): a linear term in M-DPA's
  objective, discriminator guidance of the x0 estimate for a schedule (`dpa_guidance.critic`);
- ``interval``: guidance within an interval of noise levels only;
- ``contacts``: the foot-contact projection of the x0 estimates at late steps (`dpa_edge.generation.contacts`).

A weak twin or a critic made for another model is refused, naming the difference.
"""

from __future__ import annotations

from pathlib import Path

import torch

from dpa_edge.generation.motion_critic import MotionCritic, model_sha256
from dpa_edge.io.readers import MotionFileError, reading
from dpa_edge.model.pretrained import PretrainedModel

__all__ = ["REALISM_ADDONS", "check_weak_twin", "load_critic", "parse_realism"]

REALISM_ADDONS = ("weak", "critic", "interval", "contacts")


def parse_realism(text: str) -> tuple[str, ...]:
    """``"none"`` -> (), ``"all"`` -> every add-on, else the comma-separated names, in `REALISM_ADDONS` order."""
    names = [name.strip() for name in str(text).split(",") if name.strip()]
    if names == ["none"]:
        return ()
    if names == ["all"]:
        return REALISM_ADDONS
    unknown = [name for name in names if name not in REALISM_ADDONS]
    if unknown or not names:
        raise ValueError(f"unknown realism add-on {', '.join(map(repr, unknown)) or repr(text)}: the valid ones are "
                         f"{', '.join(REALISM_ADDONS)} (comma-separated), 'all' or 'none'")
    return tuple(name for name in REALISM_ADDONS if name in names)


def check_weak_twin(model: PretrainedModel, weak: PretrainedModel) -> None:
    """Refuse a weak twin that is not of `model`'s own kind: classes, features, window, normaliser."""
    problems = []
    if weak.classes != model.classes:
        problems.append(f"its classes {list(weak.classes)} are not the model's {list(model.classes)}")
    for name in ("nfeats", "seq_len"):
        mine, theirs = model.model.config[name], weak.model.config[name]
        if mine != theirs:
            problems.append(f"its {name} is {theirs}, the model's {mine}")
    a, b = model.normalizer, weak.normalizer
    if a.root_velocity != b.root_velocity or not all(
            torch.equal(getattr(a, f), getattr(b, f)) for f in ("scale", "offset", "data_min", "data_max")):
        problems.append("its normaliser differs from the model's (it was fitted on other data)")
    if problems:
        raise ValueError(f"the weak twin {weak.directory} is not a twin of the model {model.directory}: "
                         + "; ".join(problems))


def load_critic(directory: str | Path, model: PretrainedModel) -> MotionCritic:
    """The critic in `directory`, refused unless it was made for `model` (its weights' SHA-256 and sizes)."""
    directory = Path(directory)
    config = directory / "config.json"
    if not config.is_file():
        raise FileNotFoundError(f"{directory} holds no critic: {config.name} is missing (make one with "
                                f"`dpa-motion critic --model DIR`)")
    with reading(directory, "a motion critic saved by dpa_edge.generation.motion_critic"):
        critic = MotionCritic.from_pretrained(directory).eval()
    expected = model_sha256(model.directory)
    problems = []
    if critic.config.model_sha256 != expected:
        problems.append(f"it knows the samples of the model with weights {critic.config.model_sha256[:12] or '?'}..., "
                        f"this model's are {expected[:12]}...")
    if critic.config.nfeats != model.model.config.nfeats:
        problems.append(f"it reads {critic.config.nfeats} features, the model makes {model.model.config.nfeats}")
    if tuple(critic.config.classes) != model.classes:
        problems.append(f"its classes {list(critic.config.classes)} are not the model's {list(model.classes)}")
    if problems:
        raise MotionFileError(directory, "the critic was made for another model: " + "; ".join(problems))
    return critic
