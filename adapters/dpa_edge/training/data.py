"""The training data of a run: its windows, augmented, normalised, and the batches of every step."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import torch

from dpa_edge.data import WindowSet, feature_windows, mirror_windows, rotate_heading
from dpa_edge.data.sources import (
    DataSpec,
    SplitWindows,
    check_trainable,
    load_split_windows,
)
from dpa_edge.model.recipe import (  # re-exported: the recipe is training's configuration
    TrainConfig,
    steps_per_epoch,
)
from dpa_edge.model.representation import MinMaxNormalizer


@dataclass(frozen=True)
class TrainData:
    """Normalised training features with their labels, the normaliser, the class names and each row's clip."""

    features: torch.Tensor
    labels: torch.Tensor
    normalizer: MinMaxNormalizer
    classes: tuple[str, ...]
    counts: dict[str, int] = field(default_factory=dict)
    clip_names: tuple[str, ...] = ()

    @property
    def sigma_data(self) -> float:
        """The std of the normalised features, for the model's preconditioning."""
        return float(self.features.std())


def data_spec(config: TrainConfig, aist_dir: str | None = None, amass_dir: str | None = None,
              humanml3d_index: str | None = None, classes: Sequence[str] | None = None) -> DataSpec:
    """The `DataSpec` of a run: the config's data set, window, stride and seed, with the folders of your data."""
    return DataSpec(dataset=config.dataset, aist_dir=aist_dir, amass_dir=amass_dir, humanml3d_index=humanml3d_index,
                    window=config.window, stride=config.stride, seed=config.seed,
                    classes=None if classes is None else tuple(classes))  # fmt: skip


def load_training_data(spec: DataSpec, report: Callable[[str], None] | None = print) -> SplitWindows:
    """Both splits of `spec`, their summary printed through `report`; refused if a class has no training window.

    The summary (`DataSummary.table`) is reported before the refusal, so the table shows which class is empty;
    then each warning (`DataSummary.warnings`) as a ``warning:`` line.
    """
    say = report or (lambda line: None)
    split = load_split_windows(spec, progress=say)
    say(split.summary.table())
    check_trainable(split.summary)
    for warning in split.summary.warnings():
        say(f"warning: {warning}")
    return split


def augment(windows: WindowSet, config: TrainConfig) -> WindowSet:
    """The windows plus their mirror images (`mirror`) and `heading_copies` randomly turned copies."""
    parts = [windows] + ([mirror_windows(windows)] if config.mirror else [])
    generator = torch.Generator().manual_seed(config.seed)
    base = list(parts)
    for _ in range(config.heading_copies):
        for part in base:
            angles = (torch.rand(len(part), generator=generator, dtype=torch.float64) * 2 * math.pi).float()
            parts.append(rotate_heading(part, angles))
    return WindowSet(
        torch.cat([p.local_rotations for p in parts]), torch.cat([p.root_positions for p in parts]),
        torch.cat([p.labels for p in parts]), windows.classes, sum((p.clip_names for p in parts), ()),
    )


def prepare_data(windows: WindowSet, config: TrainConfig, normalizer: MinMaxNormalizer | None = None) -> TrainData:
    """Augment, featurise and normalise training windows; the normaliser is fit on them unless given."""
    if windows.local_rotations.shape[1] != config.window:
        raise ValueError(f"`windows` must have {config.window} frames (the config's window), "
                         f"got {windows.local_rotations.shape[1]}")
    if config.num_classes is not None and config.num_classes != len(windows.classes):
        raise ValueError(f"`num_classes` is {config.num_classes} but the data has {len(windows.classes)} classes "
                         f"{list(windows.classes)}")
    if len(windows) == 0:
        raise ValueError(f"no training windows of {config.window} frames: every sequence is shorter than a window "
                         "(or there is none)")  # fmt: skip
    bad = ~(torch.isfinite(windows.local_rotations).flatten(1).all(1) & torch.isfinite(windows.root_positions)
            .flatten(1).all(1))  # fmt: skip
    if bad.any():
        names = sorted({windows.clip_names[i] for i in bad.nonzero().flatten().tolist()} if windows.clip_names else [])
        raise ValueError(f"{int(bad.sum())} training windows hold NaN or infinite values (clips {names[:8]}"
                         f"{' ...' if len(names) > 8 else ''})")  # fmt: skip
    augmented = augment(windows, config)
    features = feature_windows(augmented).float()
    if normalizer is None:
        normalizer = MinMaxNormalizer.fit(features, root_velocity=config.root_velocity)
    elif normalizer.root_velocity != config.root_velocity:
        raise ValueError(f"the normaliser's `root_velocity` is {normalizer.root_velocity} but the config's is "
                         f"{config.root_velocity}")
    return TrainData(normalizer.normalize(features), augmented.labels.long(), normalizer, tuple(windows.classes),
                     windows.counts(), tuple(augmented.clip_names))


_STREAM_EPOCH, _STREAM_STEP, _STREAM_DROPOUT, _STREAM_BALANCED = 1, 2, 3, 4


def _stream_seed(seed: int, stream: int, index: int, process: int = 0) -> int:
    """A distinct 63-bit seed for (run seed, stream, index, process)."""
    return (((seed * 1_000_003 + stream) * 2**24 + process) * 2**28 + index) % 2**63


def batch_indices(step: int, labels: torch.Tensor, config: TrainConfig, process: int = 0,
                  num_processes: int = 1) -> torch.Tensor:
    """The share of process `process` of the windows of global batch `step`, seeded by the step.

    Epoch-wise seeded permutations, or with `config.class_balance` a class-balanced draw with replacement.
    """
    num_windows = len(labels)
    size = min(config.batch_size, num_windows)
    if config.class_balance:
        weights = 1.0 / torch.bincount(labels)[labels].double()
        generator = torch.Generator().manual_seed(_stream_seed(config.seed, _STREAM_BALANCED, step))
        return torch.multinomial(weights, size, replacement=True, generator=generator)[process::num_processes]
    per_epoch = steps_per_epoch(num_windows, config.batch_size)
    epoch, position = divmod(step, per_epoch)
    generator = torch.Generator().manual_seed(_stream_seed(config.seed, _STREAM_EPOCH, epoch))
    order = torch.randperm(num_windows, generator=generator)
    return order[position * size:(position + 1) * size][process::num_processes]
