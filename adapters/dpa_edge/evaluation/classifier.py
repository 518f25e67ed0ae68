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
input noise.

Saved the diffusers way (``config.json`` + safetensors, no pickle) with `save_pretrained` /
`from_pretrained`; the standardisation statistics are buffers, the class names are configuration.

Two ship with `dpa_edge`, beside the default model (`dpa_edge.evaluation.instruments`): ``pretrained/classifier``,
the 30-frame instrument of the evaluation's transition metrics (``train_classifier(embedded_windows("train"),
seed=0)``, its held-out accuracy in ``accuracy.json``), and ``pretrained/classifier_10f``, the fine instrument
(the same training on 10-frame pieces, ``frames=10``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from diffusers import ConfigMixin, ModelMixin
from diffusers.configuration_utils import register_to_config
from torch import nn

from dpa_edge.data.windows import WindowSet, mirror_windows
from dpa_edge.model.representation import FPS, MinMaxNormalizer, features_to_positions
from dpa_edge.model.skeleton import SMPL_JOINT_NAMES, forward_kinematics

__all__ = [
    "MotionClassifier",
    "accuracy",
    "canonical_positions",
    "motion_positions",
    "train_classifier",
    "window_positions",
]


_LHIP, _RHIP = SMPL_JOINT_NAMES.index("lhip"), SMPL_JOINT_NAMES.index("rhip")
KERNEL_SIZE = 5
INPUT_NOISE = 0.05
"""Std of the Gaussian noise added to standardised inputs while training (robustness to generated motion)."""
INPUT_CLIP = 8.0
"""Standardised inputs are clipped to +-this, so that one outlier frame (a seam jump) cannot dominate a window."""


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


# transition fidelity


