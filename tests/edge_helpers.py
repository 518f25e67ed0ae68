"""Helpers that several `dpa_edge` test modules share (not collected: the name does not start with ``test_``)."""

import torch

from dpa_edge import cli
from dpa_edge.data.windows import WindowSet
from dpa_edge.evaluation.classifier import MotionClassifier
from dpa_edge.model.network import DanceDecoder
from dpa_edge.model.representation import MinMaxNormalizer, motion_to_features


def run(capsys, *argv):
    """``dpa-motion ARGV`` in process: ``(exit code, stdout, stderr)``."""
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def tiny_compare_inputs(windows: WindowSet) -> tuple[DanceDecoder, MinMaxNormalizer, MotionClassifier]:
    """What `compare.compare` runs on in the tiny runs: an untrained tiny DanceDecoder of the windows'
    length and classes (seeded), the normaliser fitted to `windows` and an untrained 4-frame classifier."""
    torch.manual_seed(0)
    model = DanceDecoder(nfeats=139, seq_len=windows.root_positions.shape[1], latent_dim=16, ff_size=32,
                         num_layers=1, num_heads=2, cond_feature_dim=None, num_classes=len(windows.classes)).eval()
    normalizer = MinMaxNormalizer.fit(motion_to_features(windows.local_rotations, windows.root_positions))
    classifier = MotionClassifier(classes=windows.classes, hidden=4, window=4).eval()
    return model, normalizer, classifier
