"""Timelines: long-range transitions through more than two domains, and the conditions of every segment.

A timeline is a list of waypoints ``[(c_0, s_0), ..., (c_{J-1}, s_{J-1})]``: condition ``c_j`` holds at
segment ``s_j``, with ``0 = s_0 < s_1 < ... < s_{J-1} = K - 1`` (``-1`` may stand for the last segment).
Every segment k with ``s_j <= k < s_{j+1}`` mixes the pair ``(A, B) = (c_j, c_{j+1})`` with its own weight
``w_k``; the last segment takes the last pair ``(c_{J-2}, c_{J-1})``. The weights are pinned to

    w_{s_j} = 0 for j < J - 1,   w_{K-1} = 1,

so that every waypoint segment is exactly its waypoint's condition. The pinned segments cut the K
segments into intervals; initial weights and heuristic schedules run from 0 to 1 within each interval
(:func:`segment_positions`). Two waypoints at 0 and K - 1 are the plain source/target transition
(``DEFAULT_PINS``).

Conditions are tensors (:func:`as_condition`): a class id ``torch.tensor(3)`` (a Python int is taken as one), an
embedding ``(E,)``, a feature window ``(L, C)``; a leading K axis gives each segment its own (``per_segment``).
Per-sample conditions (``batch_size`` set, the sampler's ``per_sample=True``) put a batch axis of B (or 1, shared)
before all of that, so that batch element b travels between its own conditions; the pins and the timeline's
segment indices are shared by the batch.
"""

from __future__ import annotations

import operator
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from .energy import DEFAULT_PINS, normalize_pins

Waypoint = tuple[torch.Tensor, int]


@dataclass(frozen=True)
class SegmentConditions:
    """The conditions of each segment's three predictions, each (K, *S), and the pins of the weights.

    With ``per_sample`` the conditions are (B, K, *S): batch element b's own (:func:`segment_conditions`).
    """

    null: torch.Tensor
    source: torch.Tensor
    target: torch.Tensor
    pins: dict[int, float]
    per_sample: bool = False


def check_timeline_indices(indices: Sequence[int], num_segments: int) -> tuple[int, ...]:
    """The waypoints' segment indices, validated and with ``-1`` resolved to ``K - 1``."""
    K = int(num_segments)
    if len(indices) < 2:
        raise ValueError(f"`timeline` needs at least 2 waypoints (source and target), got {len(indices)}.")
    resolved = []
    for j, index in enumerate(indices):
        try:
            s = operator.index(index)
        except TypeError:
            raise TypeError(f"`timeline[{j}]` segment index must be an int, got {type(index).__name__}.") from None
        if not -1 <= s < K:
            raise ValueError(f"`timeline[{j}]` segment index {s} is out of range for {K} segments "
                             f"(0..{K - 1}, or -1 for the last).")
        resolved.append(s % K)
    if any(b <= a for a, b in zip(resolved, resolved[1:])):
        raise ValueError(f"`timeline` segment indices must be strictly increasing, got {[int(i) for i in indices]}.")
    if resolved[0] != 0:
        raise ValueError(f"the first waypoint of `timeline` must be at segment 0, got {resolved[0]}.")
    if resolved[-1] != K - 1:
        raise ValueError(f"the last waypoint of `timeline` must be at the last segment {K - 1} (or -1), "
                         f"got {resolved[-1]}.")
    return tuple(resolved)


def timeline_pins(indices: Sequence[int], num_segments: int) -> dict[int, float]:
    """``{s_j: 0}`` for every waypoint but the last, and ``{K - 1: 1}``."""
    indices = check_timeline_indices(indices, num_segments)
    return {**{s: 0.0 for s in indices[:-1]}, indices[-1]: 1.0}


def segment_intervals(indices: Sequence[int], num_segments: int) -> torch.Tensor:
    """(K,) long: the j of the waypoint pair ``(c_j, c_{j+1})`` each segment mixes (the last: J - 2)."""
    starts = torch.tensor(check_timeline_indices(indices, num_segments)[:-1])
    return torch.searchsorted(starts, torch.arange(int(num_segments)), right=True) - 1


def segment_positions(pins: Mapping[int, float] | None, num_segments: int, **like) -> torch.Tensor:
    """Each segment's position in [0, 1] within its interval between pinned segments, (K,).

    With pinned segments ``0 = s_0 < ... < s_m = K - 1``, segment k in ``[s_j, s_{j+1})`` sits at
    ``u_k = (k - s_j) / (s_{j+1} - s_j)`` and the last at ``u = 1``; ``DEFAULT_PINS`` give ``k / (K - 1)``,
    bit-identical to ``torch.linspace(0, 1, K)``. ``like`` holds ``dtype`` and ``device``.
    """
    K = int(num_segments)
    stops = sorted(normalize_pins(DEFAULT_PINS if pins is None else pins, K))
    if not stops or stops[0] != 0 or stops[-1] != K - 1:
        raise ValueError(f"`pins` must pin the first and the last segment (0 and {K - 1}) to cut the segments "
                         f"into intervals, got pins at {stops}.")
    pieces = [torch.linspace(0.0, 1.0, b - a + 1, **like)[:-1] for a, b in zip(stops, stops[1:])]
    return torch.cat(pieces + [torch.ones(1, **like)])


def resolve_positions(pins: Mapping[int, float] | None, num_segments: int, positions: torch.Tensor | None = None,
                      **like) -> torch.Tensor:
    """``positions`` (K,) checked and cast to ``like``, or :func:`segment_positions` of ``pins`` when None."""
    K = int(num_segments)
    if positions is None:
        return segment_positions(pins, K, **like)
    positions = torch.as_tensor(positions)
    if tuple(positions.shape) != (K,) or not torch.isfinite(positions).all():
        raise ValueError(f"`positions` must be ({K},) finite segment positions, got shape {tuple(positions.shape)}.")
    return positions.to(**like)


def window_conditions(conds: SegmentConditions, start: int, size: int) -> SegmentConditions:
    """The conditions of segments ``start .. start + size - 1`` of a longer layout, with the pins that fall there.

    Pins keep their values, re-indexed from the window's first segment; a window may hold no pin at all. Give
    the guidance the window's slice of the global :func:`segment_positions` as ``positions``, so that its
    initial weights and schedules follow the global layout.
    """
    axis = 1 if conds.per_sample else 0  # the K axis
    K = conds.null.shape[axis]
    if not (0 <= int(start) and 1 <= int(size) and int(start) + int(size) <= K):
        raise ValueError(f"a window of {size} segments from segment {start} must lie within the {K} segments.")
    window = slice(int(start), int(start) + int(size))
    index = (slice(None),) * axis + (window,)
    pins = {k - window.start: w for k, w in conds.pins.items() if window.start <= k < window.stop}
    return SegmentConditions(conds.null[index], conds.source[index], conds.target[index], pins, conds.per_sample)


def segment_conditions(
    null: torch.Tensor,
    num_segments: int,
    source: torch.Tensor | None = None,
    target: torch.Tensor | None = None,
    timeline: Sequence[Waypoint] | None = None,
    per_segment: bool | None = None,
    device: torch.device | str | None = None,
    batch_size: int | None = None,
) -> SegmentConditions:
    """Per-segment conditions and pins from ``source``/``target`` or from a ``timeline`` (not both).

    Args:
        null: the unconditional condition; a leading K axis gives each segment its own.
        num_segments: K >= 2.
        source: the condition of the first segment (pins ``DEFAULT_PINS``).
        target: the condition of the last segment.
        timeline: ``[(condition, segment_index), ...]`` waypoints (module docstring); conditions have the
            layout of ``null``.
        per_segment: whether conditions carry a leading K axis; None infers it (see :func:`stack_conditions`).
        device: where the conditions go.
        batch_size: per-sample conditions: every condition (``null`` included) has a leading batch axis of this
            size B, or 1 to share it (``null[None]``), before the K axis; None (default): shared by the batch.

    Returns:
        :class:`SegmentConditions` with (K, *S) null, source and target conditions and normalised pins,
        (B, K, *S) and ``per_sample=True`` with ``batch_size``.
    """
    K = int(num_segments)
    per_sample = batch_size is not None
    if timeline is None:
        if source is None or target is None:
            raise ValueError("pass `source` and `target`, or a `timeline` of (condition, segment_index) waypoints.")
        named = {"null": null, "source": source, "target": target}
        conds = stack_conditions(named, K, per_segment, device, batch_size)
        return SegmentConditions(*conds, pins=normalize_pins(DEFAULT_PINS, K), per_sample=per_sample)
    if source is not None or target is not None:
        raise ValueError("`timeline` replaces `source` and `target`: pass either the pair or the timeline, not both.")
    conditions, indices = _split_timeline(timeline)
    intervals = segment_intervals(indices, K)
    named = {"null": null, **{f"timeline[{j}]": c for j, c in enumerate(conditions)}}
    null_c, *waypoints = stack_conditions(named, K, per_segment, device, batch_size)
    waypoints = torch.stack(waypoints)  # (J, K, *S), per sample (J, B, K, *S)
    if per_sample:
        waypoints = waypoints.transpose(1, 2)  # (J, K, B, *S)
    j, k = intervals.to(waypoints.device), torch.arange(K, device=waypoints.device)
    source_c, target_c = waypoints[j, k], waypoints[j + 1, k]
    if per_sample:
        source_c, target_c = source_c.transpose(0, 1), target_c.transpose(0, 1)  # (B, K, *S)
    return SegmentConditions(null_c, source_c, target_c, pins=timeline_pins(indices, K), per_sample=per_sample)


def as_condition(value, name: str, device: torch.device | str | None = None) -> torch.Tensor:
    """A condition as a tensor on ``device``: tensors (and NumPy arrays) as given, an int as a 0-d long class id.

    Python floats, strings, bools, lists, None and other objects are refused with a TypeError naming ``name``:
    a float may be a class id or an embedding entry, so only a tensor says which.
    """
    if isinstance(value, (torch.Tensor, np.ndarray)):
        return torch.as_tensor(value, device=device)
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return torch.tensor(int(value), dtype=torch.long, device=device)
    got = "None" if value is None else f"{type(value).__name__} {value!r}"[:80]
    raise TypeError(f"`{name}` must be a tensor: a class id as torch.tensor(3) (or the int 3), an embedding as a "
                    f"float tensor (E,), a feature window (L, C), or per-segment conditions with a leading K axis "
                    f"(torch.tensor([0, 0, 2]) for K=3); got {got}.")


def stack_conditions(conds: Mapping[str, torch.Tensor], num_segments: int, per_segment: bool | None,
                     device, batch_size: int | None = None) -> list[torch.Tensor]:
    """Each named condition as (K, *S): shared ones are repeated, per-segment ones (leading K axis) kept.

    With ``per_segment=None`` a condition counts as per-segment when it has one more dimension than the
    smallest of them and that dimension is K. With ``batch_size`` B every condition is per sample: its leading
    batch axis of B (or 1, repeated) is kept in front, the rest is read as above, and the result is (B, K, *S).
    Conditions go through :func:`as_condition`.
    """
    tensors = {name: as_condition(c, name, device) for name, c in conds.items()}
    lead = 0 if batch_size is None else 1
    if batch_size is not None:
        tensors = {name: _batch_axis(c, name, int(batch_size)) for name, c in tensors.items()}
    min_dim = min(c.dim() for c in tensors.values()) - lead
    out = []
    for name, c in tensors.items():
        inner = c.shape[lead:]  # the condition of one sample
        segmented = per_segment if per_segment is not None else (len(inner) == min_dim + 1 and inner[0] == num_segments)
        if segmented:
            if len(inner) == 0 or inner[0] != num_segments:
                where = "a leading axis" if lead == 0 else "an axis after the batch axis"
                raise ValueError(f"per-segment `{name}` must have {where} of {num_segments} segments, "
                                 f"got shape {tuple(c.shape)}.")
            out.append(c)
        else:
            out.append(c.unsqueeze(lead).expand(c.shape[:lead] + (num_segments,) + inner))
    base = {tuple(c.shape[lead + 1:]) for c in out}
    if len(base) != 1:
        hint = "" if lead else "; per-sample conditions (one per batch element) need `per_sample=True`"
        raise ValueError(f"the conditions ({', '.join(tensors)}) must share one shape per segment, "
                         f"got {sorted(base)}{hint}.")
    return out


def _batch_axis(condition: torch.Tensor, name: str, batch_size: int) -> torch.Tensor:
    """A per-sample condition (B or 1, ...) expanded to (B, ...), refused without a leading batch axis."""
    if condition.dim() == 0 or condition.shape[0] not in (1, batch_size):
        raise ValueError(f"per-sample `{name}` must have a leading batch axis of {batch_size} (or 1 to share it "
                         f"across the batch, e.g. `{name}[None]`), got shape {tuple(condition.shape)}.")
    return condition.expand((batch_size,) + condition.shape[1:])


def _split_timeline(timeline: Sequence[Waypoint]) -> tuple[list[torch.Tensor], list[int]]:
    """Conditions and segment indices of ``[(condition, segment_index), ...]``, refusing other entries."""
    waypoints = list(timeline)
    for j, waypoint in enumerate(waypoints):
        if not (isinstance(waypoint, (tuple, list)) and len(waypoint) == 2):
            size = f" of length {len(waypoint)}" if isinstance(waypoint, (tuple, list)) else ""
            raise ValueError(f"`timeline[{j}]` must be a (condition, segment_index) pair, "
                             f"got {type(waypoint).__name__}{size}.")
    return [c for c, _ in waypoints], [s for _, s in waypoints]
