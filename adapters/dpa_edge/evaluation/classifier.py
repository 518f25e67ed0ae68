"""A small motion-style classifier, to tell whether a window of motion looks like the source or the target.

It measures transition fidelity (docs/method.md, "Evaluation"): slid along a generated long sequence, its
target-class probability should rise from ~0 at the start to ~1 at the end, gradually.

Design. A 1D temporal conv net over joint positions, not over the model's normalised features, so that it
judges the motion a viewer sees (FK of any representation), shares nothing with the generator's feature
space and is blind to the normaliser. Each window is put in a canonical frame first: the frame-0 root moved
to the origin horizontally (the height is kept: lying on the floor is a style cue) and turned about the
vertical so that the frame-0 hip axis (rhip -> lhip) lies along +x, which removes the heading the classes do
not depend on. Per frame it reads the canonical joint positions and their velocities (``fps`` times the
frame difference), standardised per channel by training statistics and clipped to +-8 (a seam jump in
generated motion is a velocity outlier that must not decide the class; seams are measured separately).
Three conv layers (kernel 5, the last dilated) and mean plus max pooling over time feed a linear head, so any
window of at least one frame is accepted (it is trained on the data's windows, 1 s). Training uses
class-balanced cross-entropy (the source class dominates the data), left/right mirrored copies and small
input noise; it runs in about a minute and a half on one CPU core.

Saved the diffusers way (``config.json`` + safetensors, no pickle) with `save_pretrained` /
`from_pretrained`; the standardisation statistics are buffers, the class names are configuration.

Two ship with `dpa_edge`, beside the default model: `DEFAULT_CLASSIFIER_DIR` (``pretrained/classifier``, the
30-frame instrument of the evaluation's transition metrics, ``train_classifier(embedded_windows("train"),
seed=0)``, its held-out accuracy in ``accuracy.json``) and `DEFAULT_FINE_CLASSIFIER_DIR`
(``pretrained/classifier_10f``, the fine instrument: the same training on 10-frame pieces, ``frames=10``).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from diffusers import ConfigMixin, ModelMixin
from diffusers.configuration_utils import register_to_config
from torch import nn

from dpa_edge.data.windows import WindowSet, cut_windows, mirror_windows
from dpa_edge.model.folder import PRETRAINED_DIR
from dpa_edge.model.representation import FPS, MinMaxNormalizer, features_to_positions
from dpa_edge.model.skeleton import SMPL_JOINT_NAMES, forward_kinematics

__all__ = [
    "DEFAULT_CLASSIFIER_DIR",
    "DEFAULT_FINE_CLASSIFIER_DIR",
    "CLASSIFIER_RECORD",
    "DEFAULT_FINE_FRAMES",
    "NO_FINE",
    "MotionClassifier",
    "accuracy",
    "MIN_RISE",
    "RISE_LEVELS",
    "cache_folders",
    "cached_classifier",
    "canonical_positions",
    "classifier_folders",
    "held_out_accuracy",
    "max_drop",
    "motion_positions",
    "rise_length",
    "sequence_probabilities",
    "target_probability",
    "load_classifier",
    "train_classifier",
    "transition_metrics",
    "window_positions",
]

DEFAULT_CLASSIFIER_DIR = PRETRAINED_DIR / "classifier"
"""The shipped motion classifier of the transition metrics (30-frame windows, the embedded data's classes)."""
DEFAULT_FINE_CLASSIFIER_DIR = PRETRAINED_DIR / "classifier_10f"
"""The shipped fine transition instrument (the same classifier trained on 10-frame pieces)."""
DEFAULT_FINE_FRAMES = 10
"""Default window of the fine transition instrument (the evaluation's ``fine_classifier``): a third of a second."""
NO_FINE = "none"
"""``--fine-classifier none``: no fine transition instrument (no ``fine`` scores)."""
CLASSIFIER_RECORD = "accuracy.json"
"""Beside a saved classifier: its held-out accuracy and what it was trained on (`cached_classifier`)."""

_LHIP, _RHIP = SMPL_JOINT_NAMES.index("lhip"), SMPL_JOINT_NAMES.index("rhip")
KERNEL_SIZE = 5
INPUT_NOISE = 0.05
"""Std of the Gaussian noise added to standardised inputs while training (robustness to generated motion)."""
INPUT_CLIP = 8.0
"""Standardised inputs are clipped to +-this, so that one outlier frame (a seam jump) cannot dominate a window."""
RISE_LEVELS = (0.1, 0.9)
"""The rise length runs between these fractions of a curve's rise from its start to its end."""
MIN_RISE = 0.5
"""A sequence whose target probability rises by less than this has no rise length (it did not transition)."""


def canonical_positions(positions: torch.Tensor) -> torch.Tensor:
    """Positions (N, T, J, 3), Z-up, moved so that frame 0's root is at the horizontal origin facing +x.

    The horizontal offset of the frame-0 root is removed (height kept) and each window is turned about z
    so that its frame-0 hip axis (rhip -> lhip) points along +x.
    """
    if positions.dim() != 4 or positions.shape[-1] != 3 or positions.shape[2] <= max(_LHIP, _RHIP):
        raise ValueError(f"`positions` must be (N, T, J >= 3, 3) Z-up joint positions, got {tuple(positions.shape)}")
    origin = positions[:, :1, :1].clone()
    origin[..., 2] = 0.0
    across = positions[:, 0, _LHIP] - positions[:, 0, _RHIP]
    angle = torch.atan2(across[:, 1], across[:, 0])
    cos, sin = torch.cos(-angle), torch.sin(-angle)
    zeros, ones = torch.zeros_like(cos), torch.ones_like(cos)
    turn = torch.stack([cos, -sin, zeros, sin, cos, zeros, zeros, zeros, ones], dim=-1).reshape(-1, 1, 1, 3, 3)
    return (turn @ (positions - origin)[..., None])[..., 0]


def _frame_inputs(positions: torch.Tensor, fps: float) -> torch.Tensor:
    """Canonical positions and velocities per frame: (N, T, J, 3) -> (N, T, 6J)."""
    canonical = canonical_positions(positions)
    velocity = torch.zeros_like(canonical)
    velocity[:, 1:] = (canonical[:, 1:] - canonical[:, :-1]) * fps
    return torch.cat([canonical.flatten(2), velocity.flatten(2)], dim=-1)


def motion_positions(motion: torch.Tensor, normalizer: MinMaxNormalizer | None = None) -> torch.Tensor:
    """Joint positions (..., T, J, 3), Z-up, of positions or EDGE features (..., T, 4 + 3 + 6J).

    Args:
        motion: joint positions (..., T, J, 3) (returned as they are) or features; features are
            unnormalised by `normalizer` first when given (the generator's output), then put through FK.
        normalizer: the generator's normaliser, for normalised features.

    Returns:
        (..., T, J, 3) joint positions.
    """
    if motion.dim() >= 3 and motion.shape[-1] == 3:
        return motion
    if normalizer is not None:
        motion = normalizer.unnormalize(motion)
    return features_to_positions(motion)


def window_positions(windows: WindowSet) -> torch.Tensor:
    """Joint positions (N, T, 22, 3), Z-up, of data windows by FK."""
    return forward_kinematics(windows.local_rotations, windows.root_positions)


class MotionClassifier(ModelMixin, ConfigMixin):
    """A 1D temporal conv net over canonical joint positions and velocities -> class logits.

    Args:
        classes: the class names, in label order.
        num_joints: joints per frame J (22 for the embedded set).
        hidden: channels of the conv layers.
        window: frames of the training windows (the default window of `sequence_probabilities`).
        fps: frame rate of the motion (velocities are per second).
        dropout: dropout before the head.
    """

    @register_to_config
    def __init__(
        self,
        classes: Sequence[str] = (),
        num_joints: int = 22,
        hidden: int = 64,
        window: int = 30,
        fps: float = FPS,
        dropout: float = 0.1,
    ) -> None:
        super().__init__()
        if len(classes) < 2:
            raise ValueError(f"`classes` must name at least 2 classes, got {list(classes)}")
        channels = 6 * num_joints
        self.register_buffer("input_mean", torch.zeros(channels))
        self.register_buffer("input_std", torch.ones(channels))
        pad = KERNEL_SIZE // 2
        self.encoder = nn.Sequential(
            nn.Conv1d(channels, hidden, KERNEL_SIZE, padding=pad), nn.GELU(),
            nn.Conv1d(hidden, hidden, KERNEL_SIZE, padding=pad), nn.GELU(),
            nn.Conv1d(hidden, hidden, KERNEL_SIZE, padding=2 * pad, dilation=2), nn.GELU(),
        )
        self.head = nn.Sequential(nn.Dropout(dropout), nn.Linear(2 * hidden, len(classes)))

    @property
    def classes(self) -> tuple[str, ...]:
        """The class names, in label order."""
        return tuple(self.config.classes)

    def class_index(self, name: str) -> int:
        """The label of class `name` (a ValueError lists the valid names)."""
        if name not in self.classes:
            raise ValueError(f"unknown class {name!r}; the classifier knows {list(self.classes)}")
        return self.classes.index(name)

    def inputs(self, positions: torch.Tensor) -> torch.Tensor:
        """Standardised, clipped per-frame inputs (N, T, 6J) of positions (N, T, J, 3)."""
        frames = _frame_inputs(positions.to(self.input_mean.dtype), self.config.fps)
        return ((frames - self.input_mean) / self.input_std).clamp(-INPUT_CLIP, INPUT_CLIP)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        """Logits (N, C) of standardised inputs (N, T, 6J) (see `inputs`)."""
        hidden = self.encoder(inputs.transpose(1, 2))
        return self.head(torch.cat([hidden.mean(dim=-1), hidden.amax(dim=-1)], dim=-1))

    @torch.no_grad()
    def predict_proba(
        self, motion: torch.Tensor, normalizer: MinMaxNormalizer | None = None, batch_size: int = 512
    ) -> torch.Tensor:
        """Class probabilities (N, C) of motion windows.

        Args:
            motion: (N, T, J, 3) Z-up joint positions, or (N, T, 4 + 3 + 6J) EDGE features (see
                `motion_positions`).
            normalizer: unnormalises features first (the generator's output is normalised).
            batch_size: windows per forward pass.

        Returns:
            (N, C) probabilities, columns in the order of `classes`.
        """
        positions = motion_positions(motion, normalizer)
        if positions.dim() != 4 or positions.shape[2] != self.config.num_joints:
            raise ValueError(
                f"`motion` must hold windows of {self.config.num_joints} joints, got positions {tuple(positions.shape)}"
            )
        was_training = self.training
        self.eval()
        chunks = [self(self.inputs(chunk)).softmax(dim=-1) for chunk in positions.split(batch_size)]
        self.train(was_training)
        return torch.cat(chunks)


def _balanced_weights(labels: torch.Tensor, num_classes: int) -> torch.Tensor:
    """Cross-entropy class weights ``N / (C * count)`` (absent classes weigh 0)."""
    counts = torch.bincount(labels, minlength=num_classes).to(torch.float32)
    return torch.where(counts > 0, len(labels) / (num_classes * counts.clamp(min=1)), torch.zeros_like(counts))


def _fit_statistics(classifier: MotionClassifier, positions: torch.Tensor) -> None:
    """Set the classifier's input mean and std from training positions."""
    frames = _frame_inputs(positions, classifier.config.fps).flatten(0, 1)
    classifier.input_mean.copy_(frames.mean(dim=0))
    classifier.input_std.copy_(frames.std(dim=0).clamp(min=1e-6))


def train_classifier(
    windows: WindowSet,
    *,
    epochs: int = 20,
    batch_size: int = 128,
    lr: float = 2e-3,
    weight_decay: float = 1e-2,
    hidden: int = 64,
    mirror: bool = True,
    seed: int = 0,
) -> MotionClassifier:
    """Train a `MotionClassifier` on data windows (the training split), class-balanced.

    Args:
        windows: the training windows; their classes become the classifier's.
        epochs: passes over the (mirrored) windows.
        batch_size: windows per step.
        lr: AdamW learning rate (cosine-decayed to 0).
        weight_decay: AdamW weight decay.
        hidden: conv channels.
        mirror: add left/right mirrored copies of every window.
        seed: seeds the initialisation, the batches and the input noise.

    Returns:
        The trained classifier, in eval mode.
    """
    if epochs < 1 or batch_size < 1:
        raise ValueError(f"`epochs` and `batch_size` must be >= 1, got {epochs} and {batch_size}")
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    parts = [windows, mirror_windows(windows)] if mirror else [windows]
    positions = torch.cat([window_positions(part) for part in parts]).to(torch.float32)
    labels = torch.cat([part.labels for part in parts])
    classifier = MotionClassifier(
        classes=tuple(windows.classes), num_joints=positions.shape[2], hidden=hidden, window=positions.shape[1]
    )
    _fit_statistics(classifier, positions)
    _fit(classifier, classifier.inputs(positions), labels, epochs, batch_size, lr, weight_decay, generator)
    return classifier.eval()


def _fit(classifier: MotionClassifier, inputs: torch.Tensor, labels: torch.Tensor, epochs: int, batch_size: int,
         lr: float, weight_decay: float, generator: torch.Generator) -> None:
    """The training loop: AdamW, cosine decay, class-balanced cross-entropy, input noise."""
    loss_fn = nn.CrossEntropyLoss(weight=_balanced_weights(labels, len(classifier.classes)))
    optimizer = torch.optim.AdamW(classifier.parameters(), lr=lr, weight_decay=weight_decay)
    steps = epochs * math.ceil(len(labels) / batch_size)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=steps)
    classifier.train()
    for _ in range(epochs):
        for batch in torch.randperm(len(labels), generator=generator).split(batch_size):
            noisy = inputs[batch] + INPUT_NOISE * torch.randn(inputs[batch].shape, generator=generator)
            loss = loss_fn(classifier(noisy), labels[batch])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            scheduler.step()


def accuracy(classifier: MotionClassifier, windows: WindowSet) -> dict:
    """Accuracy, balanced accuracy and per-class recall of `classifier` on labelled windows.

    Args:
        classifier: the classifier; its classes must be the windows' classes.
        windows: labelled windows (e.g. the held-out split).

    Returns:
        ``{"accuracy", "balanced_accuracy", "recall": {class: value}, "count": {class: n}}``.
    """
    if tuple(windows.classes) != classifier.classes:
        raise ValueError(f"`windows` has classes {list(windows.classes)}, the classifier {list(classifier.classes)}")
    predicted = classifier.predict_proba(window_positions(windows)).argmax(dim=-1)
    hits = predicted == windows.labels
    recall, count = {}, {}
    for index, name in enumerate(classifier.classes):
        members = windows.labels == index
        count[name] = int(members.sum())
        if count[name]:
            recall[name] = float(hits[members].float().mean())
    return {
        "accuracy": float(hits.float().mean()),
        "balanced_accuracy": sum(recall.values()) / len(recall),
        "recall": recall,
        "count": count,
    }


def sequence_probabilities(
    classifier: MotionClassifier,
    sequence: torch.Tensor,
    normalizer: MinMaxNormalizer | None = None,
    window: int | None = None,
    stride: int = 1,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Class probabilities of sliding windows along long sequences.

    Args:
        classifier: the classifier.
        sequence: (B, T, J, 3) Z-up joint positions or (B, T, 4 + 3 + 6J) features (see `motion_positions`).
        normalizer: unnormalises features first.
        window: frames per window; defaults to the classifier's training window.
        stride: frames between window starts.

    Returns:
        ``(probabilities (B, W, C), centres (W,))``: the frame at the centre of each window.
    """
    positions = motion_positions(sequence, normalizer)
    window = classifier.config.window if window is None else int(window)
    if positions.dim() != 4 or not 1 <= window <= positions.shape[1] or stride < 1:
        raise ValueError(
            f"need (B, T, J, 3) positions with T >= `window` and `stride` >= 1, got {tuple(positions.shape)}, "
            f"window={window}, stride={stride}"
        )
    starts = torch.arange(0, positions.shape[1] - window + 1, stride)
    windows = torch.stack([positions[:, s : s + window] for s in starts.tolist()], dim=1)
    probabilities = classifier.predict_proba(windows.flatten(0, 1)).unflatten(0, windows.shape[:2])
    return probabilities, starts.to(torch.float32) + (window - 1) / 2


def target_probability(
    classifier: MotionClassifier,
    sequence: torch.Tensor,
    target: str,
    normalizer: MinMaxNormalizer | None = None,
    window: int | None = None,
    stride: int = 1,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The probability of class `target` along long sequences: ``(curve (B, W), centres (W,))``.

    Arguments as `sequence_probabilities`; `target` is a class name of the classifier.
    """
    index = classifier.class_index(target)
    probabilities, centres = sequence_probabilities(classifier, sequence, normalizer, window, stride)
    return probabilities[..., index], centres


# transition fidelity


def _first_crossing(level: np.ndarray, centres: np.ndarray, threshold: float) -> float:
    """The (linearly interpolated) position where `level` first reaches `threshold`; NaN if never."""
    above = np.flatnonzero(level >= threshold)
    if len(above) == 0:
        return math.nan
    i = above[0]
    if i == 0:
        return float(centres[0])
    fraction = (threshold - level[i - 1]) / (level[i] - level[i - 1])
    return float(centres[i - 1] + fraction * (centres[i] - centres[i - 1]))


def rise_length(curve: np.ndarray, centres: np.ndarray | None = None, levels: tuple[float, float] = RISE_LEVELS,
                min_rise: float = MIN_RISE) -> float:
    """Frames between the curve's first crossings of 10% and 90% of its rise from start to end.

    Args:
        curve: (W,) target probability along a sequence.
        centres: (W,) frame of each value (default 0..W-1).
        levels: the two fractions of the rise (default 10% and 90%).
        min_rise: a curve rising by less than this (end - start) has no rise length.

    Returns:
        The rise length in frames, NaN where the curve does not rise by `min_rise`.
    """
    curve = np.asarray(curve, dtype=np.float64)
    centres = np.arange(len(curve), dtype=np.float64) if centres is None else np.asarray(centres, np.float64)
    span = curve[-1] - curve[0]
    if span < min_rise:
        return math.nan
    level = (curve - curve[0]) / span
    return _first_crossing(level, centres, levels[1]) - _first_crossing(level, centres, levels[0])


def max_drop(curve: np.ndarray) -> float:
    """The largest fall of a curve below its running maximum (0 for a non-decreasing curve)."""
    curve = np.asarray(curve, dtype=np.float64)
    return float((np.maximum.accumulate(curve) - curve).max())


def transition_metrics(target_curves: np.ndarray, source_start: np.ndarray, centres: np.ndarray,
                       tolerance: float = 0.1) -> dict:
    """Transition fidelity of sequences from their target-probability curves.

    Args:
        target_curves: (S, W) target probability along each sequence.
        source_start: (S,) source probability of each sequence's first window.
        centres: (W,) frame of each window centre.
        tolerance: the mean curve counts as monotone when it never falls more than this.

    Returns:
        Mean start/end probabilities, the mean curve's rise length, largest drop and monotonicity, the
        per-sequence median rise and drop, the fraction of sequences that rise by `MIN_RISE`, the curve.
    """
    mean_curve = target_curves.mean(axis=0)
    rises = np.array([rise_length(c, centres) for c in target_curves])
    drops = np.array([max_drop(c) for c in target_curves])
    return {
        "source_prob_start": float(source_start.mean()),
        "target_prob_start": float(target_curves[:, 0].mean()),
        "target_prob_end": float(target_curves[:, -1].mean()),
        "rise_frames": rise_length(mean_curve, centres),
        "max_drop": max_drop(mean_curve),
        "monotone": bool(max_drop(mean_curve) <= tolerance),
        "rise_frames_median": float(np.nanmedian(rises)) if np.isfinite(rises).any() else math.nan,
        "max_drop_median": float(np.median(drops)),
        "transition_rate": float(np.isfinite(rises).mean()),
        "curve": mean_curve.tolist(),
        "curve_centres": np.asarray(centres, dtype=np.float64).tolist(),
    }


def load_classifier(directory: str | Path | None, train_windows: WindowSet | None = None,
                    seed: int = 0, frames: int | None = None) -> MotionClassifier:
    """The classifier saved in `directory`, else one trained on `train_windows` (saved there when given).

    Args:
        directory: a `MotionClassifier.save_pretrained` folder, or None.
        train_windows: the training split, used when `directory` holds no classifier.
        seed: the training seed.
        frames: train on the windows cut into pieces of this many frames (`cut_windows`; the fine instrument);
            a loaded classifier must have been trained on such windows.

    Returns:
        The classifier, in eval mode.
    """
    if directory is not None and (Path(directory) / "config.json").is_file():
        classifier = MotionClassifier.from_pretrained(directory).eval()
        if frames is not None and classifier.config.window != frames:
            raise ValueError(f"the classifier in {directory} was trained on {classifier.config.window}-frame "
                             f"windows, not {frames}: pass its length or another folder")
        return classifier
    if train_windows is None:
        raise ValueError(f"no classifier in {directory} and no `train_windows` to train one")
    classifier = train_classifier(train_windows if frames is None else cut_windows(train_windows, frames), seed=seed)
    if directory is not None:
        classifier.save_pretrained(directory)
    return classifier


def _shipped_fits(directory: Path, window: int, classes: Sequence[str]) -> bool:
    """Whether the shipped classifier in `directory` reads `window`-frame windows and knows every class of `classes`."""
    config = json.loads((directory / "config.json").read_text(encoding="utf-8"))
    return config.get("window") == window and set(classes) <= set(config.get("classes", ()))


def classifier_folders(classifier: str | Path | None, fine_classifier: str | Path | None, fine_frames: int,
                       window: int, classes: Sequence[str], cache_dir: str | Path | None = None
                       ) -> tuple[Path | None, Path | None, bool]:
    """The folders of the evaluation's transition instruments: ``(classifier, fine one, whether the fine one is used)``.

    Args:
        classifier: the classifier's folder (``--classifier``), or None for the shipped one.
        fine_classifier: the fine instrument's folder (``--fine-classifier``), None for the shipped one, or
            `NO_FINE` (any case) for none.
        fine_frames: the fine instrument's window (``--fine-frames``).
        window: the model's segment length, the classifier's window.
        classes: the model's classes.
        cache_dir: where classifiers trained for a model are kept (its folder): `cache_folders`.

    Returns:
        Without a folder, the shipped one (`DEFAULT_CLASSIFIER_DIR`, `DEFAULT_FINE_CLASSIFIER_DIR`) when it fits
        (`window` or `fine_frames`, and `classes`), else the one cached in `cache_dir` (``classifier``,
        ``classifier_<fine_frames>f``; `cached_classifier`) or, without `cache_dir`, None (`load_classifier` then
        trains one on the training split without saving it); with `NO_FINE`, no fine folder and False.
    """
    cached = (None, None) if cache_dir is None else cache_folders(cache_dir, fine_frames)
    folder = None if classifier is None else Path(classifier)
    if folder is None:
        folder = DEFAULT_CLASSIFIER_DIR if _shipped_fits(DEFAULT_CLASSIFIER_DIR, window, classes) else cached[0]
    if fine_classifier is not None and str(fine_classifier).lower() == NO_FINE:
        return folder, None, False
    fine = None if fine_classifier is None else Path(fine_classifier)
    if fine is None:
        shipped = _shipped_fits(DEFAULT_FINE_CLASSIFIER_DIR, fine_frames, classes)
        fine = DEFAULT_FINE_CLASSIFIER_DIR if shipped else cached[1]
    return folder, fine, True


def cache_folders(model_dir: str | Path, fine_frames: int) -> tuple[Path, Path]:
    """Where the classifiers trained for a model are kept: ``model_dir/classifier``, ``model_dir/classifier_<n>f``."""
    return Path(model_dir) / "classifier", Path(model_dir) / f"classifier_{int(fine_frames)}f"


def held_out_accuracy(classifier: MotionClassifier, windows: WindowSet) -> dict:
    """`accuracy` on labelled windows whose classes are all the classifier's (in any order, or a subset of them)."""
    unknown = [name for name in windows.classes if name not in classifier.classes]
    if unknown:
        raise ValueError(f"the classifier knows {list(classifier.classes)}, not the windows' classes {unknown}")
    relabel = torch.tensor([classifier.classes.index(name) for name in windows.classes], dtype=torch.long)
    relabelled = WindowSet(windows.local_rotations, windows.root_positions, relabel[windows.labels],
                           classifier.classes, windows.clip_names)  # fmt: skip
    return accuracy(classifier, relabelled)


def _record(directory: Path) -> dict | None:
    """The training record (`CLASSIFIER_RECORD`) of a cached classifier, or None if absent or unreadable."""
    try:
        record = json.loads((directory / CLASSIFIER_RECORD).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def _stale(directory: Path, wanted: dict) -> str | None:
    """Why the classifier cached in `directory` cannot be reused for `wanted` (None: it can)."""
    if not (directory / "config.json").is_file():
        return "none cached yet"
    record = _record(directory)
    if record is None:
        return f"no readable {CLASSIFIER_RECORD} beside it"
    changed = [key for key, value in wanted.items() if record.get(key) != value]
    return f"it was trained with another {' and '.join(changed)}" if changed else None


def cached_classifier(directory: str | Path | None, train_windows: WindowSet, test_windows: WindowSet, *,
                      data: dict | None = None, frames: int | None = None, seed: int = 0, save: bool = True,
                      report: Callable[[str], None] | None = None) -> tuple[MotionClassifier, dict]:
    """A model's own transition classifier: the one cached in `directory` if it fits, else one trained now.

    A cached one is reused when its `CLASSIFIER_RECORD` says it was trained on the same data (`data`, e.g. the
    model's `DataSpec.to_dict`), classes, window and seed; otherwise one is trained on `train_windows` (cut into
    `frames`-frame pieces for a fine instrument), scored on `test_windows` (cut the same way) and, with `save`,
    written to `directory` with its record (the held-out accuracy, the training time, what it was trained on).
    The files are written to a temporary folder beside it first, so an interrupted run leaves no half classifier.

    Args:
        directory: the cache folder (`cache_folders`), or None to train without saving.
        train_windows: the model's training windows.
        test_windows: its held-out windows (the same classes), for the accuracy.
        data: what identifies the training data in the record (JSON-able).
        frames: the fine instrument's window; None: the windows' own length.
        seed: the training seed.
        save: write the classifier (False on the processes other than the main one).
        report: called with one line: what was loaded or trained, and the held-out accuracy.

    Returns:
        ``(classifier in eval mode, record)``; the record's ``"held_out"`` is `accuracy` on the held-out windows
        and ``"reused"`` says whether it came from the cache.
    """
    say = report or (lambda line: None)
    train = train_windows if frames is None else cut_windows(train_windows, frames)
    test = test_windows if frames is None else cut_windows(test_windows, frames)
    window = train.local_rotations.shape[1]
    wanted = {"classes": list(train.classes), "window": window, "seed": seed, "data": data}
    folder = None if directory is None else Path(directory)
    why = "not saved" if folder is None else _stale(folder, wanted)
    if folder is not None and why is None:
        classifier = MotionClassifier.from_pretrained(folder).eval()
        record = _record(folder) or {}
        say(f"classifier ({window} frames): reusing {folder}; held-out {_accuracy_line(record['held_out'])}")
        return classifier, {**record, "reused": True}
    start = time.perf_counter()
    classifier = train_classifier(train, seed=seed)
    seconds = time.perf_counter() - start
    record = {**wanted, "train_seconds": round(seconds, 2), "train_windows": len(train.labels),
              "trained_on": "the model's training split", "held_out": accuracy(classifier, test),
              "train_balanced_accuracy": accuracy(classifier, train)["balanced_accuracy"]}  # fmt: skip
    where = "not saved"
    if folder is not None and save:
        _save_atomically(classifier, record, folder)
        where = f"saved in {folder}"
    say(f"classifier ({window} frames): trained on {len(train.labels)} training windows in {seconds:.1f} s "
        f"({why}), {where}; held-out {_accuracy_line(record['held_out'])}")  # fmt: skip
    return classifier, {**record, "reused": False}


def _accuracy_line(held_out: dict) -> str:
    """``accuracy 0.93, balanced 0.88 on 120 windows`` of an `accuracy` result."""
    return (f"accuracy {held_out['accuracy']:.3f}, balanced {held_out['balanced_accuracy']:.3f} on "
            f"{sum(held_out['count'].values())} windows")


def _save_atomically(classifier: MotionClassifier, record: dict, folder: Path) -> None:
    """Write the classifier and its record into `folder` by way of a temporary folder beside it."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f".{folder.name}-", dir=folder.parent) as staging:
        staged = Path(staging)
        classifier.save_pretrained(staged)
        (staged / CLASSIFIER_RECORD).write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
        folder.mkdir(exist_ok=True)
        (folder / CLASSIFIER_RECORD).unlink(missing_ok=True)  # the record last: a half-written folder is stale
        for path in sorted(staged.iterdir(), key=lambda p: p.name == CLASSIFIER_RECORD):
            os.replace(path, folder / path.name)
