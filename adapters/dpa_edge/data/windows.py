"""Windows, splits and augmentation: the paper's rules for the real data sets, and the embedded set's own.

Real data sets (AIST++, AMASS / HumanML3D), as the paper: 5 s windows (150 frames at 30 fps), stride 0.5 s
(15 frames), an 80/20 split by sequence (per class, seeded; a class of two or more sequences keeps at least one
on each side) before windowing. `dpa_edge.data.sources` reads whole data sets this way.

The embedded set (`embedded_windows`): its DeepMimic clips last 1-4 s, so by default 1 s (30-frame) windows
with a stride of 5 frames; clips marked ``wrap`` are tiled end to end to `wrap_seconds` (root heading and
displacement carried over, a short blend at the seam); each clip is split by time (first 80 % of frames
train, the rest held out after a gap of one window); a target class with fewer than `min_train_windows`
training windows is merged into its neighbour (`catalog.NEIGHBOURS`). Held-out windows of a tiled clip
repeat its cycle: they test generalisation over time within a clip, not to new captures.

Mirroring (left/right) and heading rotation are optional augmentations on window sets. The normaliser
(`dpa_edge.model.representation.MinMaxNormalizer`) must be fit on the training split only.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import torch

from dpa_edge.checks import check_choice
from dpa_edge.data.catalog import CLASSES, NEIGHBOURS, SOURCE_CLASS
from dpa_edge.data.embedded import embedded_clips
from dpa_edge.data.motion import MotionClip
from dpa_edge.data.resample import slerp_matrices
from dpa_edge.model.representation import motion_to_features
from dpa_edge.model.skeleton import SMPL_22

__all__ = [
    "EMBEDDED_STRIDE",
    "EMBEDDED_WINDOW",
    "PAPER_STRIDE",
    "PAPER_WINDOW",
    "SPLITS",
    "WindowSet",
    "clip_windows",
    "cut_windows",
    "dataset_windows",
    "embedded_window_counts",
    "embedded_windows",
    "feature_windows",
    "merge_small_classes",
    "mirror_windows",
    "print_window_counts",
    "rotate_heading",
    "sequence_split",
    "split_clip_by_time",
    "stack_clip_windows",
    "tile_clip",
]

PAPER_WINDOW, PAPER_STRIDE = 150, 15
EMBEDDED_WINDOW, EMBEDDED_STRIDE = 30, 5
SPLITS = ("train", "test")
TRAIN_FRACTION = 0.8
WRAP_SECONDS = 20.0
SEAM_BLEND_FRAMES = 5
MIN_TRAIN_WINDOWS = 20

# SMPL-22 joint index of each joint's mirror image (left <-> right), and the body-frame reflection x -> -x.
_SWAPPED = {name: {"l": "r", "r": "l"}.get(name[0], "") + name[1:] for name in SMPL_22.names}
_MIRROR = tuple(
    SMPL_22.names.index(_SWAPPED[n]) if _SWAPPED[n] in SMPL_22.names else i for i, n in enumerate(SMPL_22.names)
)
_REFLECT = torch.diag(torch.tensor([-1.0, 1.0, 1.0]))


@dataclass(frozen=True)
class WindowSet:
    """Fixed-length motion windows with class labels.

    Attributes:
        local_rotations: (N, T, 22, 3, 3) local joint rotations (root global), Z-up.
        root_positions: (N, T, 3) root positions, Z-up.
        labels: (N,) int64 index into `classes`.
        classes: the class names.
        clip_names: (N,) the clip each window comes from.
    """

    local_rotations: torch.Tensor
    root_positions: torch.Tensor
    labels: torch.Tensor
    classes: tuple[str, ...]
    clip_names: tuple[str, ...]

    def __len__(self) -> int:
        return self.labels.shape[0]

    def counts(self) -> dict[str, int]:
        """Windows per class (every class of `classes`, zero included)."""
        found = Counter(self.labels.tolist())
        return {name: found.get(i, 0) for i, name in enumerate(self.classes)}


def _check_positive_int(value: int, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"`{name}` must be a positive integer, got {value!r}")


def clip_windows(num_frames: int, window: int, stride: int) -> list[int]:
    """Start frames of the windows of length `window` every `stride` frames that fit in `num_frames`."""
    _check_positive_int(window, "window")
    _check_positive_int(stride, "stride")
    return list(range(0, num_frames - window + 1, stride))


def _yaw(root_rotation: torch.Tensor) -> torch.Tensor:
    """Heading angle about z of Z-up root rotations (..., 3, 3), from the body's left (x) axis."""
    return torch.atan2(root_rotation[..., 1, 0], root_rotation[..., 0, 0])


def _z_rotation(angle: torch.Tensor) -> torch.Tensor:
    """Rotations (..., 3, 3) by `angle` (...) radians about z."""
    c, s, zero, one = torch.cos(angle), torch.sin(angle), torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack((c, -s, zero, s, c, zero, zero, zero, one), dim=-1).reshape(*angle.shape, 3, 3)


def _next_cycle(
    clip: MotionClip, end_rotations: torch.Tensor, end_root: torch.Tensor, blend: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Frames 1.. of `clip` placed so that its frame 0 lands on the given end pose, blended at the seam."""
    rotations, roots = clip.local_rotations, clip.root_positions
    turn = _z_rotation(_yaw(end_rotations[0]) - _yaw(rotations[0, 0]))
    new_rotations = rotations.clone()
    new_rotations[:, 0] = turn @ rotations[:, 0]
    new_roots = (roots - roots[0]) @ turn.transpose(0, 1) + end_root
    new_roots[:, 2] = roots[:, 2]
    # Seam: frame 0 of the new cycle should equal the end pose; carry the difference and fade it out.
    delta = new_rotations[0].transpose(-1, -2) @ end_rotations
    weight = (1.0 - torch.arange(rotations.shape[0], dtype=rotations.dtype) / blend).clamp_min(0.0)
    eye = torch.eye(3, dtype=rotations.dtype).expand_as(delta)
    correction = slerp_matrices(eye.expand_as(rotations), delta.expand_as(rotations), weight[:, None].expand(-1, 22))
    new_rotations = new_rotations @ correction
    new_roots = new_roots + weight[:, None] * (end_root - new_roots[0])
    return new_rotations[1:], new_roots[1:]


def tile_clip(clip: MotionClip, min_frames: int, blend: int = SEAM_BLEND_FRAMES) -> MotionClip:
    """Repeat a looping clip end to end until it has at least `min_frames` frames.

    Each new cycle starts where the last ended (its first frame is the previous last frame, so it is
    dropped), turned by the heading change of a cycle and moved by its displacement; the pose difference
    at the seam fades out over `blend` frames.
    """
    _check_positive_int(blend, "blend")
    if clip.num_frames < 2:
        raise ValueError(f"clip {clip.name!r} has {clip.num_frames} frame(s); tiling needs at least 2")
    rotations, roots = [clip.local_rotations], [clip.root_positions]
    total = clip.num_frames
    while total < min_frames:
        new_rotations, new_roots = _next_cycle(clip, rotations[-1][-1], roots[-1][-1], blend)
        rotations.append(new_rotations)
        roots.append(new_roots)
        total += new_rotations.shape[0]
    return replace(clip, local_rotations=torch.cat(rotations), root_positions=torch.cat(roots))


def split_clip_by_time(
    clip: MotionClip, window: int, train_fraction: float = TRAIN_FRACTION
) -> tuple[MotionClip, MotionClip]:
    """Split a clip in time: the first `train_fraction` of frames, then the rest after a `window`-frame gap."""
    if not 0.0 < train_fraction < 1.0:
        raise ValueError(f"`train_fraction` must be in (0, 1), got {train_fraction}")
    cut = round(clip.num_frames * train_fraction)
    held = min(cut + window, clip.num_frames)
    return _slice(clip, 0, cut), _slice(clip, held, clip.num_frames)


def _slice(clip: MotionClip, start: int, stop: int) -> MotionClip:
    return replace(
        clip, local_rotations=clip.local_rotations[start:stop], root_positions=clip.root_positions[start:stop]
    )


def _stack_windows(
    clips: Sequence[MotionClip], window: int, stride: int, classes: Sequence[str], relabel: Mapping[str, str]
) -> WindowSet:
    """Cut every clip into windows and stack them; `relabel` maps merged class names."""
    rotations, roots, labels, names = [], [], [], []
    for clip in clips:
        label = classes.index(relabel.get(clip.label, clip.label))
        for start in clip_windows(clip.num_frames, window, stride):
            rotations.append(clip.local_rotations[start : start + window])
            roots.append(clip.root_positions[start : start + window])
            labels.append(label)
            names.append(clip.name)
    if not rotations:
        empty = torch.zeros(0, window, 22, 3, 3)
        return WindowSet(empty, torch.zeros(0, window, 3), torch.zeros(0, dtype=torch.long), tuple(classes), ())
    return WindowSet(torch.stack(rotations), torch.stack(roots), torch.tensor(labels), tuple(classes), tuple(names))


def merge_small_classes(
    train_counts: Mapping[str, int], min_train_windows: int, neighbours: Mapping[str, tuple[str, ...]] = NEIGHBOURS
) -> dict[str, str]:
    """Which classes merge into which: target classes below `min_train_windows` join a neighbour.

    Repeatedly the smallest such class joins the first of its `neighbours` (followed through earlier
    merges) that is another class; the source class and classes without a neighbour never merge.
    """
    merged: dict[str, str] = {}
    counts = dict(train_counts)

    def resolve(name: str) -> str:
        while name in merged:
            name = merged[name]
        return name

    while True:
        small = sorted(
            (n for n in counts if n not in merged and n != SOURCE_CLASS and counts[n] < min_train_windows),
            key=lambda n: (counts[n], n),
        )
        choices = ((n, [resolve(t) for t in neighbours.get(n, ()) if t in counts]) for n in small)
        found = next(((n, next(t for t in ts if t != n)) for n, ts in choices if any(t != n for t in ts)), None)
        if found is None:
            return {name: resolve(name) for name in merged}
        name, target = found
        merged[name] = target
        counts[target] += counts[name]


def _embedded_split_clips(clips: Sequence[MotionClip], window: int, wrap_seconds: float) -> dict[str, list[MotionClip]]:
    """The embedded clips, wrap clips tiled, split by time into ``train`` and ``test`` parts."""
    parts: dict[str, list[MotionClip]] = {split: [] for split in SPLITS}
    for clip in clips:
        if clip.wrap:
            clip = tile_clip(clip, math.ceil(wrap_seconds * clip.fps))
        train, test = split_clip_by_time(clip, window)
        parts["train"].append(train)
        parts["test"].append(test)
    return parts


def _embedded_plan(
    clips: Sequence[MotionClip], window: int, stride: int, wrap_seconds: float, min_train_windows: int
) -> tuple[dict[str, list[MotionClip]], list[str], dict[str, str]]:
    """The embedded split parts, the classes kept and the merges (class -> class it joins)."""
    if wrap_seconds < 0:
        raise ValueError(f"`wrap_seconds` must be >= 0, got {wrap_seconds}")
    parts = _embedded_split_clips(clips, window, wrap_seconds)
    classes = [c for c in CLASSES if any(clip.label == c for clip in clips)]
    classes += sorted({clip.label for clip in clips} - set(classes))
    train_counts = Counter()
    for clip in parts["train"]:
        train_counts[clip.label] += len(clip_windows(clip.num_frames, window, stride))
    merged = merge_small_classes({c: train_counts[c] for c in classes}, min_train_windows)
    return parts, [c for c in classes if c not in merged], merged


def embedded_windows(
    split: str = "train",
    window: int = EMBEDDED_WINDOW,
    stride: int = EMBEDDED_STRIDE,
    wrap_seconds: float = WRAP_SECONDS,
    min_train_windows: int = MIN_TRAIN_WINDOWS,
    clips: Sequence[MotionClip] | None = None,
) -> WindowSet:
    """Windows of the embedded set for one split under its own rules (module docstring).

    Args:
        split: ``"train"`` or ``"test"`` (held out).
        window: frames per window; defaults to 30 (1 s).
        stride: frames between window starts; defaults to 5.
        wrap_seconds: wrap clips are tiled to at least this long; 0 disables tiling. Defaults to 20 s.
        min_train_windows: target classes with fewer training windows merge into a neighbour; 0 never merges.
        clips: the clips; defaults to `embedded_clips()`.

    Returns:
        The windows; `WindowSet.classes` lists the classes left after merging.
    """
    check_choice("split", split, SPLITS)
    clips = embedded_clips() if clips is None else clips
    parts, kept, merged = _embedded_plan(clips, window, stride, wrap_seconds, min_train_windows)
    return _stack_windows(parts[split], window, stride, kept, merged)


def embedded_window_counts(
    window: int = EMBEDDED_WINDOW,
    stride: int = EMBEDDED_STRIDE,
    wrap_seconds: float = WRAP_SECONDS,
    min_train_windows: int = MIN_TRAIN_WINDOWS,
    clips: Sequence[MotionClip] | None = None,
) -> dict[str, dict[str, int]]:
    """Windows per class for each split of the embedded set (arguments as `embedded_windows`)."""
    clips = embedded_clips() if clips is None else clips
    parts, kept, merged = _embedded_plan(clips, window, stride, wrap_seconds, min_train_windows)
    counts = {split: dict.fromkeys(kept, 0) for split in SPLITS}
    for split, members in parts.items():
        for clip in members:
            counts[split][merged.get(clip.label, clip.label)] += len(clip_windows(clip.num_frames, window, stride))
    return counts


def print_window_counts(counts: Mapping[str, Mapping[str, int]]) -> None:
    """Print a class x split table of window counts (as `embedded_window_counts` returns)."""
    classes = list(next(iter(counts.values())))
    print(f"{'class':<12}" + "".join(f"{split:>8}" for split in counts))
    for name in classes:
        print(f"{name:<12}" + "".join(f"{counts[split].get(name, 0):>8}" for split in counts))
    print(f"{'total':<12}" + "".join(f"{sum(c.values()):>8}" for c in counts.values()))


def sequence_split(
    clips: Sequence[MotionClip], train_fraction: float = TRAIN_FRACTION, seed: int = 0
) -> tuple[list[MotionClip], list[MotionClip]]:
    """The paper's split by sequence: per class, a seeded shuffle, the first `train_fraction` for training.

    A class of two or more sequences keeps at least one on each side (two sequences split 1 / 1, not 2 / 0);
    a class of one sequence has it in training only.
    """
    if not 0.0 < train_fraction < 1.0:
        raise ValueError(f"`train_fraction` must be in (0, 1), got {train_fraction}")
    generator = torch.Generator().manual_seed(seed)
    train, test = [], []
    for label in sorted({clip.label for clip in clips}):
        members = sorted((c for c in clips if c.label == label), key=lambda c: c.name)
        order = torch.randperm(len(members), generator=generator).tolist()
        cut = round(len(members) * train_fraction)
        if len(members) >= 2:
            cut = min(max(cut, 1), len(members) - 1)
        train += [members[i] for i in order[:cut]]
        test += [members[i] for i in order[cut:]]
    return train, test


def stack_clip_windows(
    clips: Sequence[MotionClip], classes: Sequence[str], window: int = PAPER_WINDOW, stride: int = PAPER_STRIDE
) -> WindowSet:
    """Every `window`-frame window every `stride` frames of each clip, labelled by its index in `classes`.

    A clip shorter than `window` gives none; a clip whose label is not in `classes` is refused.
    """
    unknown = sorted({clip.label for clip in clips} - set(classes))
    if unknown:
        raise ValueError(f"clips of classes {unknown} are not among `classes` {list(classes)}")
    return _stack_windows(clips, window, stride, classes, {})


def dataset_windows(
    clips: Sequence[MotionClip],
    split: str = "train",
    window: int = PAPER_WINDOW,
    stride: int = PAPER_STRIDE,
    train_fraction: float = TRAIN_FRACTION,
    seed: int = 0,
) -> WindowSet:
    """Windows of a real data set (AIST++, AMASS) with the paper's settings: 150 frames, stride 15, 80/20."""
    check_choice("split", split, SPLITS)
    parts = dict(zip(SPLITS, sequence_split(clips, train_fraction, seed)))
    classes = sorted({clip.label for clip in clips})
    return _stack_windows(parts[split], window, stride, classes, {})


def cut_windows(windows: WindowSet, frames: int) -> WindowSet:
    """Every window cut into consecutive, non-overlapping pieces of `frames` frames (a shorter rest is dropped).

    Piece j of every window comes after all pieces j - 1 (labels and clip names repeat accordingly).
    """
    length = windows.local_rotations.shape[1]
    _check_positive_int(frames, "frames")
    if frames > length:
        raise ValueError(f"`frames` must be at most the windows' {length} frames, got {frames}")
    starts = range(0, length - frames + 1, frames)

    def cut(x: torch.Tensor) -> torch.Tensor:
        return torch.cat([x[:, s : s + frames] for s in starts])

    return WindowSet(cut(windows.local_rotations), cut(windows.root_positions), windows.labels.repeat(len(starts)),
                     windows.classes, tuple(windows.clip_names) * len(starts))


def mirror_windows(windows: WindowSet) -> WindowSet:
    """Left/right mirror images: swap SMPL's left and right joints and reflect x (body and world)."""
    reflect = _REFLECT.to(windows.local_rotations.dtype)
    rotations = reflect @ windows.local_rotations[:, :, list(_MIRROR)] @ reflect
    roots = windows.root_positions * torch.tensor([-1.0, 1.0, 1.0], dtype=windows.root_positions.dtype)
    return replace(windows, local_rotations=rotations, root_positions=roots)


def rotate_heading(windows: WindowSet, angles: torch.Tensor) -> WindowSet:
    """Turn each window by `angles` (N,) radians about the vertical through its first root position."""
    if tuple(angles.shape) != (len(windows),):
        raise ValueError(f"`angles` must be ({len(windows)},), got {tuple(angles.shape)}")
    turn = _z_rotation(angles.to(windows.local_rotations.dtype))[:, None]
    rotations = windows.local_rotations.clone()
    rotations[:, :, 0] = turn @ rotations[:, :, 0]
    pivot = windows.root_positions[:, :1] * torch.tensor([1.0, 1.0, 0.0], dtype=windows.root_positions.dtype)
    roots = ((windows.root_positions - pivot)[..., None, :] @ turn.transpose(-1, -2))[..., 0, :] + pivot
    return replace(windows, local_rotations=rotations, root_positions=roots)


def feature_windows(windows: WindowSet) -> torch.Tensor:
    """EDGE features (N, T, 4 + 3 + 6 * 22) of the windows, via `dpa_edge.model.representation`."""
    return motion_to_features(windows.local_rotations, windows.root_positions, SMPL_22)
