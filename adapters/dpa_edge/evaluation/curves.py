"""The classifier's curves along a sequence: the target probability window by window, its rise and monotonicity."""

from __future__ import annotations

import math

import numpy as np
import torch

from dpa_edge.evaluation.classifier import MotionClassifier, motion_positions
from dpa_edge.model.representation import MinMaxNormalizer

__all__ = [
    "MIN_RISE",
    "RISE_LEVELS",
    "max_drop",
    "rise_length",
    "sequence_probabilities",
    "target_probability",
    "transition_metrics",
]

RISE_LEVELS = (0.1, 0.9)
"""The rise length runs between these fractions of a curve's rise from its start to its end."""
MIN_RISE = 0.5
"""A sequence whose target probability rises by less than this has no rise length (it did not transition)."""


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
