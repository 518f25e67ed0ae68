"""The evaluation protocol's definitions: transition pairs, clip counts, GT draws, seam and gradualness rules.

Pure functions of labels, class names and joint positions (no model), shared by `dpa_edge.evaluation.compare` and the
benchmarks. Ground truth: each class's held-out windows are split into two disjoint halves (alternating
blocks of consecutive windows); the reference draw comes from one half, the Ground Truth row's draw (and the
continuation row's clips) from the other, with replacement when a half is smaller than the draw.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from dpa_edge.data.windows import WindowSet
from dpa_edge.generation.waypoints import spaced_segments
from dpa_guidance.timeline import check_timeline_indices

__all__ = [
    "GRADUAL_FRACTION",
    "JERK_WINDOW",
    "MIN_TIMELINE",
    "SEAM_RADIUS",
    "SOURCE_CLASS",
    "acceleration_profile",
    "area_under_jerk",
    "continuation_clips",
    "gradualness",
    "ground_truth_draws",
    "jerk_curve",
    "jerk_level",
    "peak_jerk",
    "protocol_counts",
    "seam_acceleration_ratio",
    "seam_frames",
    "seam_metrics",
    "share_matched_draw",
    "split_halves",
    "timeline_waypoints",
    "transition_pairs",
    "velocity_jumps",
]

SOURCE_CLASS = "everyday"
"""The default source class (the paper's aggregated everyday-motion class), when the model has it."""
MIN_TIMELINE = 3
"""A timeline row passes through at least this many classes (two are the ordinary transition rows)."""
GRADUAL_FRACTION = 0.5
"""M-DPA's rise must span at least this fraction of the linear schedule's (the gradualness requirement)."""
SHARE_MATCHED_SEED_OFFSET = 30_000_001
"""The share-matched GT draws (`share_matched_draw`) use a generator seeded ``seed + SHARE_MATCHED_SEED_OFFSET``."""
CLIP_SEED_OFFSET = 20_000_003
"""The continuation row's clips are shuffled by a generator seeded ``seed + CLIP_SEED_OFFSET``."""
JERK_WINDOW = 30
"""Frames of the window centred on each boundary in which FlowMDM's transition jerk is measured (`jerk_curve`)."""
SEAM_RADIUS = 2
"""`seam_acceleration_ratio` counts the frames within this many frames of a seam as the seam's."""


# pairs and counts


def transition_pairs(classes: Sequence[str], source: str | None = None,
                     targets: Sequence[str] | None = None) -> list[tuple[str, str]]:
    """Every transition pair the classes allow: `source` -> each target (default every other class).

    Args:
        classes: the model's class names.
        source: the source class; defaults to ``"everyday"`` when present, else ``classes[0]``.
        targets: the target classes; default all classes but the source.

    Returns:
        ``[(source, target), ...]`` in class order.
    """
    classes = list(classes)
    source = (SOURCE_CLASS if SOURCE_CLASS in classes else classes[0]) if source is None else source
    if source not in classes:
        raise ValueError(f"unknown source class {source!r}; the model has {classes}")
    targets = [c for c in classes if c != source] if targets is None else list(targets)
    bad = [t for t in targets if t not in classes or t == source]
    if bad or not targets:
        raise ValueError(f"`targets` must be classes other than the source {source!r} among {classes}, got {targets}")
    return [(source, t) for t in targets]


def timeline_waypoints(names: Sequence[str], num_segments: int, segments: Sequence[int] | None = None,
                       classes: Sequence[str] | None = None) -> list[tuple[str, int]]:
    """The timeline row's ``[(class, segment), ...]``: 3 to K classes, evenly spaced by default (0, K//2, K-1).

    Args:
        names: the classes in order (repeats allowed, e.g. a return to the source).
        num_segments: K.
        segments: the waypoint segments (0 first, K - 1 last, strictly increasing); default
            ``round_half_up(j (K - 1) / (J - 1))`` (`dpa_edge.generation.waypoints.spaced_segments`).
        classes: the model's class names; given, unknown names are refused (listing them).

    Raises:
        ValueError: fewer than `MIN_TIMELINE` or more than K names, unknown names, bad segments.
    """
    if isinstance(names, str):
        raise ValueError(f"`timeline` must be a sequence of class names, got the string {names!r}")
    names, K = list(names), int(num_segments)
    if not MIN_TIMELINE <= len(names) <= K:
        raise ValueError(f"`timeline` needs {MIN_TIMELINE} to K = {K} class names (at most one waypoint per "
                         f"segment), got {len(names)}: {names}")
    unknown = [n for n in names if classes is not None and n not in classes]
    if unknown:
        raise ValueError(f"unknown timeline class(es) {unknown}; the model's classes are: {', '.join(classes)}")
    J = len(names)
    if segments is None:
        segments = spaced_segments(J, K)
    if len(segments) != J:
        raise ValueError(f"`timeline_segments` must give one segment per class ({J}), got {list(segments)}")
    return list(zip(names, check_timeline_indices(list(segments), K)))


def protocol_counts(num_clips: int, num_segments: int, segment_length: int, overlap: int,
                    stride: int) -> tuple[int, int]:
    """``(windows per long sequence, long sequences)`` for N clips after re-slicing.

    A sequence of K segments overlapping by o has ``L + (K-1)(L-o)`` frames and
    ``(frames - L) // stride + 1`` windows; ceil(N / that) sequences give at least N windows.
    """
    frames = segment_length + (num_segments - 1) * (segment_length - overlap)
    per_sequence = (frames - segment_length) // stride + 1
    return per_sequence, math.ceil(num_clips / per_sequence)


# ground truth


def split_halves(members: np.ndarray, block: int) -> tuple[np.ndarray, np.ndarray]:
    """Alternate blocks of consecutive `members` between two halves (a single block is cut in two)."""
    if len(members) <= block:
        cut = max(1, len(members) // 2)
        return members[:cut], members[cut:]
    blocks = np.arange(len(members)) // block
    return members[blocks % 2 == 0], members[blocks % 2 == 1]


def _draw(pool: np.ndarray, count: int, rng: np.random.Generator) -> tuple[np.ndarray, bool]:
    """`count` indices from `pool`: without replacement when it is large enough, else with."""
    replace_ = len(pool) < count
    return rng.choice(pool, size=count, replace=replace_), replace_


def ground_truth_draws(labels: np.ndarray, classes: Sequence[str], cover: Sequence[str], num_clips: int,
                       seed: int = 0, block: int = 6) -> tuple[np.ndarray, np.ndarray, dict]:
    """Two disjoint class-balanced draws of data windows: the reference and the Ground Truth row's.

    Args:
        labels: (N,) class index of each data window (windows of a class in clip and time order).
        classes: the data's class names (`labels` index them).
        cover: the classes to balance over (those the generated windows cover).
        num_clips: windows per draw (split evenly over `cover`, the remainder to the first classes).
        seed: seeds the draws.
        block: consecutive windows per block; blocks alternate between the halves the two draws use.

    Returns:
        ``(reference indices, second indices, info)``; info gives per class the count drawn, the pool
        sizes of the halves and whether a draw was with replacement.
    """
    rng = np.random.default_rng(seed)
    reference, second, info = [], [], {}
    for position, name in enumerate(cover):
        if name not in classes:
            raise ValueError(f"unknown class {name!r} in `cover`; the data has {list(classes)}")
        members = np.flatnonzero(np.asarray(labels) == list(classes).index(name))
        first_half, second_half = split_halves(members, block)
        if len(first_half) == 0 or len(second_half) == 0:
            raise ValueError(f"class {name!r} has {len(members)} held-out windows; two disjoint draws need >= 2")
        count = num_clips // len(cover) + (position < num_clips % len(cover))
        drawn_a, replaced_a = _draw(first_half, count, rng)
        drawn_b, replaced_b = _draw(second_half, count, rng)
        reference.append(drawn_a)
        second.append(drawn_b)
        info[name] = {"count": int(count), "pools": [len(first_half), len(second_half)],
                      "with_replacement": bool(replaced_a or replaced_b)}
    return np.concatenate(reference), np.concatenate(second), info


def share_matched_draw(labels: np.ndarray, classes: Sequence[str], shares: dict[str, float], num_clips: int,
                       seed: int = 0, block: int = 6) -> tuple[np.ndarray, dict]:
    """Data windows whose class mix is `shares` (the classifier's reading of a method's windows).

    FID against this draw compares a method's windows with data of the same class mix, which takes the mix out
    of the score and leaves how data-like the windows are. Drawn from the same halves as the reference draw of
    `ground_truth_draws` (disjoint from the Ground Truth row's), with replacement where a half is too small.

    Args:
        labels: (N,) class index of each data window, as in `ground_truth_draws`.
        classes: the data's class names.
        shares: ``{class: fraction}``, non-negative, summing to > 0 (classes of the data only).
        num_clips: windows to draw, split over the classes by largest remainders.
        seed: seeds the draw (offset by `SHARE_MATCHED_SEED_OFFSET`).
        block: as in `ground_truth_draws` (the same halves).

    Returns:
        ``(indices, info)``; info per drawn class: the count and whether it was drawn with replacement.
    """
    unknown = sorted(set(shares) - set(classes))
    if unknown or any(not v >= 0 for v in shares.values()) or not sum(shares.values()) > 0:
        raise ValueError(f"`shares` must map classes of {list(classes)} to fractions >= 0 with a positive sum, "
                         f"got {shares}")
    names = [c for c in classes if shares.get(c, 0) > 0]
    exact = num_clips * np.array([shares[c] for c in names]) / sum(shares[c] for c in names)
    counts = np.floor(exact).astype(int)
    counts[np.argsort(counts - exact)[: num_clips - counts.sum()]] += 1  # largest remainders first
    rng = np.random.default_rng(seed + SHARE_MATCHED_SEED_OFFSET)
    drawn, info = [], {}
    for name, count in zip(names, counts.tolist()):
        if count == 0:
            continue
        pool, _ = split_halves(np.flatnonzero(np.asarray(labels) == list(classes).index(name)), block)
        indices, replaced = _draw(pool, count, rng)
        drawn.append(indices)
        info[name] = {"count": count, "with_replacement": bool(replaced)}
    return np.concatenate(drawn), info


def continuation_clips(windows: WindowSet, source: str, count: int, seed: int = 0, block: int = 6) -> np.ndarray:
    """`count` held-out windows of `source` to continue, one per sequence (indices into `windows`).

    They come from the half of the class's windows that the GT row draws from (`ground_truth_draws`), disjoint
    from the reference draw; shuffled (seeded ``seed + CLIP_SEED_OFFSET``), distinct while the pool lasts, then
    cycled.
    """
    if source not in windows.classes:
        raise ValueError(f"no held-out windows of the source class {source!r}; the data has {list(windows.classes)}")
    members = np.flatnonzero(windows.labels.numpy() == list(windows.classes).index(source))
    pool = split_halves(members, block)[1]
    if len(pool) == 0:
        raise ValueError(f"class {source!r} has {len(members)} held-out windows; continuation clips need >= 2")
    order = np.random.default_rng(seed + CLIP_SEED_OFFSET).permutation(pool)
    return order[np.arange(count) % len(order)]


# seams and gradualness


def velocity_jumps(positions: np.ndarray, fps: float) -> np.ndarray:
    """Joint-velocity change per frame, mean over joints: ``|p[t+1] - 2 p[t] + p[t-1]| fps^2``, (..., T-2).

    Entry t-1 is the jump between the velocity into frame t and out of it.
    """
    positions = np.asarray(positions, dtype=np.float64)
    second = positions[..., 2:, :, :] - 2 * positions[..., 1:-1, :, :] + positions[..., :-2, :, :]
    return np.linalg.norm(second, axis=-1).mean(axis=-1) * fps**2


def seam_frames(num_segments: int, segment_length: int, overlap: int) -> list[int]:
    """First frame after each segment's end in the assembled sequence: ``k (L-o) + L``, k = 0..K-2.

    Under hard stitching the overlaps are identical, so the only place two segments' own predictions meet
    is where segment k ends and segment k+1 continues alone.
    """
    hop = segment_length - overlap
    return [k * hop + segment_length for k in range(num_segments - 1)]


def seam_metrics(positions: np.ndarray, seams: Sequence[int], data_jumps: np.ndarray, fps: float) -> dict:
    """The velocity jump at segment seams against the data's own frame-to-frame distribution.

    Args:
        positions: (S, T, J, 3) joint positions of the assembled sequences (global, any up axis).
        seams: the seam frames b (the jump between velocities p[b-1]-p[b-2] and p[b]-p[b-1]).
        data_jumps: (M,) `velocity_jumps` of the data's frames, the reference distribution.
        fps: the frame rate.

    Returns:
        ``seam_jump`` and ``interior_jump`` (mean m/s^2 at seams and elsewhere), ``data_jump`` (the data's
        mean), ``seam_percentile`` (mean percentile of the seam jumps in the data's distribution) and its
        median, ``seam_ratio`` (seam / interior).
    """
    jumps = velocity_jumps(positions, fps)
    columns = [b - 2 for b in seams]
    at_seams = jumps[:, columns].reshape(-1)
    interior = np.delete(jumps, columns, axis=1).reshape(-1)
    reference = np.sort(np.asarray(data_jumps, dtype=np.float64).reshape(-1))
    percentiles = np.searchsorted(reference, at_seams, side="right") / len(reference) * 100
    interior_mean = float(interior.mean()) if interior.size else math.nan
    return {
        "seam_jump": float(at_seams.mean()),
        "interior_jump": interior_mean,
        "data_jump": float(reference.mean()),
        "seam_percentile": float(percentiles.mean()),
        "seam_percentile_median": float(np.median(percentiles)),
        "seam_ratio": float(at_seams.mean() / interior_mean) if interior_mean else math.nan,
    }


def _check_positions(positions: np.ndarray) -> np.ndarray:
    """`positions` as float64 (S, T, J, 3), else a ValueError naming the shape."""
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 4 or positions.shape[-1] != 3:
        raise ValueError(f"`positions` must be (sequences, frames, joints, 3), got shape {positions.shape}")
    return positions


def _frame_jerk(positions: np.ndarray) -> np.ndarray:
    """FlowMDM's per-frame jerk (S, T-3): third difference along time, L1 over xyz, max over joints (m/frame^3).

    Entry t is ``max_j |p[t+3] - 3 p[t+2] + 3 p[t+1] - p[t]|_1``, the jerk of frames t .. t+3.
    """
    return np.abs(np.diff(positions, n=3, axis=1)).sum(axis=-1).max(axis=-1)


def jerk_curve(positions: np.ndarray, boundaries: Sequence[int], window: int = JERK_WINDOW) -> np.ndarray:
    """FlowMDM's transition jerk curve (Barquero et al., CVPR 2024): the mean jerk around the boundaries.

    The jerk of a frame is the third finite difference of the joint positions along time, not divided by the
    frame time (metres / frame^3), its L1 norm over x, y, z, then the max over joints. For every boundary b the
    window of `window` frames ``[b - window // 2, b + window - window // 2)`` is cut and the jerk computed inside
    it only (``window - 3`` values: entry i is the jerk of frames ``s + i .. s + i + 3``, ``s = b - window // 2``;
    a velocity kink at frame c, i.e. a non-zero ``p[c+1] - 2 p[c] + p[c-1]``, shows at entries c - 2 - s and
    c - 1 - s). The curves of all boundaries of all sequences are averaged.

    Args:
        positions: (S, T, J, 3) joint positions in metres (global; the up axis does not matter).
        boundaries: boundary frames b (e.g. `seam_frames`), the same for every sequence. Boundaries whose
            window does not fit in ``[0, T)`` are skipped.
        window: frames per window (>= 4).

    Returns:
        The mean curve, (window - 3,), metres / frame^3.

    Raises:
        ValueError: a bad shape or window, or no boundary's window fits in the sequence.
    """
    positions = _check_positions(positions)
    window = int(window)
    if window < 4:
        raise ValueError(f"`window` must be >= 4 frames (a third difference needs 4), got {window}")
    frames, before = positions.shape[1], window // 2
    starts = [int(b) - before for b in boundaries if int(b) - before >= 0 and int(b) - before + window <= frames]
    if not starts:
        raise ValueError(f"no boundary's {window}-frame window [b - {before}, b + {window - before}) fits in the "
                         f"{frames} frames of the sequences (boundaries {list(boundaries)})")
    jerk = _frame_jerk(positions)
    return np.stack([jerk[:, s : s + window - 3] for s in starts], axis=1).mean(axis=(0, 1))


def _check_curve(curve: np.ndarray) -> np.ndarray:
    """`curve` as a non-empty float64 vector, else a ValueError."""
    curve = np.asarray(curve, dtype=np.float64)
    if curve.ndim != 1 or curve.size == 0:
        raise ValueError(f"`curve` must be a non-empty 1-D jerk curve (`jerk_curve`), got shape {curve.shape}")
    return curve


def peak_jerk(curve: np.ndarray) -> float:
    """FlowMDM's peak jerk (PJ): the max of a mean jerk curve (`jerk_curve`), metres / frame^3."""
    return float(_check_curve(curve).max())


def area_under_jerk(curve: np.ndarray, level: float) -> float:
    """FlowMDM's area under the jerk (AUJ): ``sum_i |curve[i] - level|`` over a mean jerk curve.

    Args:
        curve: a mean jerk curve (`jerk_curve`), metres / frame^3.
        level: the real data's jerk level c (`jerk_level`), same units.

    Returns:
        The area in metres / frame^3 (times frames, as the sum runs over the curve's frames).
    """
    return float(np.abs(_check_curve(curve) - float(level)).sum())


def jerk_level(positions: np.ndarray, window: int = JERK_WINDOW, stride: int | None = None) -> float:
    """The jerk level c of real motion, which `area_under_jerk` measures the deviation from.

    The mean value (over frames and windows) of the `jerk_curve` windows of `positions` at pseudo-boundaries
    ``b = window // 2 + k stride`` (every b whose window fits), so that the AUJ of real data against its own
    level is small. FlowMDM's published constants are for other data and frame rates and are not used: the level
    is measured on the data at hand, at its frame rate.

    Args:
        positions: (S, T, J, 3) joint positions of real motion (metres), T >= window.
        window: the window of `jerk_curve`.
        stride: frames between pseudo-boundaries (default `window`: disjoint windows).

    Returns:
        c, metres / frame^3.
    """
    positions = _check_positions(positions)
    stride = int(window) if stride is None else int(stride)
    if stride < 1:
        raise ValueError(f"`stride` must be >= 1, got {stride}")
    boundaries = range(int(window) // 2, positions.shape[1] + 1, stride)
    return float(jerk_curve(positions, boundaries, window).mean())


def _root_relative_acceleration(positions: np.ndarray, fps: float) -> np.ndarray:
    """Root-relative joint acceleration (S, T-2), m/s^2, mean over joints; entry t-1 is frame t."""
    positions = _check_positions(positions)
    return velocity_jumps(positions - positions[:, :, :1], fps)


def seam_acceleration_ratio(positions: np.ndarray, seams: Sequence[int], fps: float,
                            radius: int = SEAM_RADIUS) -> dict:
    """Root-relative joint acceleration near the seams over that of the other frames, per sequence.

    Positions are taken relative to each frame's root (joint 0); the acceleration of frame t is
    ``|p[t+1] - 2 p[t] + p[t-1]| fps^2`` (norm over xyz, mean over joints; frames 1 .. T-2). The seam frames are
    those within `radius` of a seam frame b (``|t - b| <= radius``), the others the interior.

    Args:
        positions: (S, T, J, 3) joint positions in metres.
        seams: the seam frames b (`seam_frames`; pseudo-seams for real clips).
        fps: the frame rate.
        radius: frames on either side of b that count as the seam's.

    Returns:
        ``ratios`` (S,): seam mean / interior mean per sequence (NaN where the interior's is 0), ``median`` (of
        the finite ratios; NaN if none), ``seam_accel`` and ``interior_accel`` (means over all sequences, m/s^2).

    Raises:
        ValueError: a negative radius, or no seam or no interior frame among frames 1 .. T-2.
    """
    if int(radius) < 0:
        raise ValueError(f"`radius` must be >= 0, got {radius}")
    acceleration = _root_relative_acceleration(positions, fps)
    frames = np.arange(1, acceleration.shape[1] + 1)
    near = np.zeros(len(frames), dtype=bool)
    for b in seams:
        near |= np.abs(frames - int(b)) <= int(radius)
    if not near.any() or near.all():
        raise ValueError(f"the seams {list(seams)} (radius {radius}) must cover some but not all of the frames "
                         f"1 .. {len(frames)} that have an acceleration")
    seam, interior = acceleration[:, near].mean(axis=1), acceleration[:, ~near].mean(axis=1)
    ratios = np.divide(seam, interior, out=np.full(len(seam), math.nan), where=interior > 0)
    finite = ratios[np.isfinite(ratios)]
    return {"ratios": ratios, "median": float(np.median(finite)) if finite.size else math.nan,
            "seam_accel": float(seam.mean()), "interior_accel": float(interior.mean())}


def acceleration_profile(positions: np.ndarray, fps: float) -> np.ndarray:
    """Mean root-relative joint acceleration per frame (m/s^2), over sequences and joints: (T-2,).

    As in `seam_acceleration_ratio` (the root's own entry is 0 and counts in the mean over joints); entry t-1 is
    frame t.
    """
    return _root_relative_acceleration(positions, fps).mean(axis=0)


def gradualness(scores: dict, linear: dict) -> dict:
    """Whether a method's transition stays gradual against the linear schedule's (the issue's requirement).

    Over the transition pairs where both rise (per-pair mean curves), ``rise_ratio`` = the method's summed rise
    length / the linear one's; gradual when ``rise_ratio >= GRADUAL_FRACTION`` and the pooled mean curve is
    monotone within the tolerance.

    Args:
        scores: a method's scores (`compare`'s per-method dict).
        linear: the linear schedule's scores.

    Returns:
        ``{"rise_ratio", "gradual"}``.
    """
    common = [p for p, v in linear["per_pair"].items()
              if _finite(v["rise_frames"]) and _finite(scores["per_pair"].get(p, {}).get("rise_frames"))]
    linear_rise = sum(linear["per_pair"][p]["rise_frames"] for p in common)
    rise = sum(scores["per_pair"][p]["rise_frames"] for p in common)
    ratio = rise / linear_rise if linear_rise > 0 else math.nan
    return {"rise_ratio": ratio, "gradual": bool(scores["monotone"] and _finite(ratio) and ratio >= GRADUAL_FRACTION)}


def _finite(value) -> bool:
    """Whether `value` is a finite number (None and NaN are not)."""
    return value is not None and math.isfinite(value)
