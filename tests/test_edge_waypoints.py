"""The shipped model and classifier: a three-waypoint timeline is recognised at each of its waypoints.

Samples one timeline everyday -> martial -> climb (segments 0, 3, 6 of K = 7) with the adapter's EDGE sampler
(DDIM, eta 1, overlap L/2, hard stitching) and M-DPA's defaults, decodes each waypoint segment (the model's
normaliser, FK) and asks the shipped motion classifier (``dpa_edge/pretrained/classifier``) which class it is.
Works with an absolute-root or a root-velocity model (`sampler_root_channels`).

What is asserted, honestly: the classifier is given a waypoint segment's own frames, its last L - o, which its
pinned prediction wrote. Its first o frames are the previous segment's tail (hard stitching), a mix of two
classes halfway through the transition, and they decide the whole window for martial. The root-velocity model
(trained to step 6953), seeds 0 and 1, 8 sequences, 25 steps, on the whole 30-frame segment: everyday 8/8 and 8/8,
martial 0/8 and 3/8, climb 8/8 and 7/8; on its own 15 frames: 8/8 and 8/8, 6/8 and 7/8, 8/8 and 8/8. The classifier
reads 15-frame held-out windows nearly as well as 30-frame ones (balanced accuracy 0.83 against 0.88; its martial
recall is 0.34 on both, so a martial segment read as martial is a strong signal).
"""

import pytest
import torch

from dpa_edge.evaluation.classifier import MotionClassifier
from dpa_edge.evaluation.instruments import DEFAULT_CLASSIFIER_DIR
from dpa_edge.generation.sampler import edge_sampling_preset, null_condition
from dpa_edge.model.pretrained import load_default
from dpa_edge.model.representation import features_to_positions, sampler_root_channels
from dpa_guidance import ControlEnergyGuidance

CLASSIFIER_DIR = DEFAULT_CLASSIFIER_DIR
TIMELINE = (("everyday", 0), ("martial", 3), ("climb", 6))
NUM_SEGMENTS, BATCH, STEPS, SEED = 7, 8, 25, 0
MIN_RECOGNISED = BATCH // 2 + 1
"""Sequences whose waypoint segment the classifier must assign to the waypoint's class: a majority."""

pytestmark = [
    pytest.mark.usefixtures("one_thread"),
    pytest.mark.skipif(not (CLASSIFIER_DIR / "config.json").is_file(), reason=f"no classifier in {CLASSIFIER_DIR}"),
]


@pytest.fixture(scope="module")
def sampled() -> dict:
    """The sampled weights and, per waypoint, the classifier's probabilities (BATCH, classes) of its own frames."""
    shipped = load_default()
    model, normalizer = shipped.model, shipped.normalizer
    classifier = MotionClassifier.from_pretrained(CLASSIFIER_DIR).eval()
    preset = edge_sampling_preset(model, root_channels=sampler_root_channels(normalizer))
    result = preset.sampler.sample(
        timeline=[(torch.tensor(shipped.class_id(name)), segment) for name, segment in TIMELINE],
        null=null_condition(model), num_segments=NUM_SEGMENTS, batch_size=BATCH, feature_dim=model.config.nfeats,
        guidance=ControlEnergyGuidance(), num_inference_steps=STEPS, eta=preset.eta,
        generator=torch.Generator().manual_seed(SEED), progress=False,
    )
    out = {"weights": result.weights, "classes": classifier.classes}
    for name, segment in TIMELINE:
        positions = features_to_positions(normalizer.unnormalize(result.segments[:, segment]))
        out[name] = classifier.predict_proba(positions[:, preset.sampler.overlap :])
    return out


def test_waypoint_segments_are_pinned_to_their_class(sampled):
    weights = sampled["weights"]
    assert weights[:, :, [s for _, s in TIMELINE[:-1]]].abs().max() == 0.0
    assert (weights[:, :, TIMELINE[-1][1]] == 1.0).all()


@pytest.mark.parametrize("name, segment", TIMELINE, ids=[name for name, _ in TIMELINE])
def test_classifier_recognises_the_waypoint_class(sampled, name, segment):
    probabilities, classes = sampled[name], sampled["classes"]
    predicted = [classes[i] for i in probabilities.argmax(dim=-1)]
    mean = probabilities[:, classes.index(name)].mean()
    assert predicted.count(name) >= MIN_RECOGNISED, (
        f"segment {segment} should read as {name!r} in >= {MIN_RECOGNISED} of {BATCH} sequences; the classifier "
        f"says {predicted} (mean P({name}) = {mean:.2f})"
    )
