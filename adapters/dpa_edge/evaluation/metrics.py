"""Dance-motion metrics: kinetic and geometric features, FID, diversity, acceleration and jerk statistics.

The default feature set (``"aist"``) reproduces the AIST++ API / Bailando++ features, quirks included
(``FACTS.md``, "Dance metrics"), so a bare call gives the numbers those references give:

- `kinetic_features` (FID_k, Div_k): per joint ``[h, v, e]``, the mean squared horizontal and vertical
  speed and the mean acceleration norm over a sliding window of +-2 frames. By default the acceleration
  keeps the references' operator-precedence slip (``v1 = p[m] - p[m-1] / dt``), which the published FID_k
  tables include; ``acceleration="corrected"`` uses ``(p[m+1] - 2 p[m] + p[m-1]) / dt**2``.
- `manual_features` (FID_m, Div_m): the fraction of frames 1..T-1 in which each of 32 boolean geometric
  relations holds (Mueller et al. 2005's relational features, as the AIST++ API computes them), velocity
  thresholds at 1/120 s per frame whatever the data's rate.
- `fid` and `diversity` standardise by the ground-truth mean and population std (+1e-10), as Bailando++.

``feature_set="paper"`` (`extract_features`) is a reconstruction, not a reference: the M-DPA paper names
its features (joint velocities and accelerations; joint positions and pairwise distances) but not their
exact form, and its ground-truth diversities (14.01, 21.97) need more dimensions than 72 and 32.

Inputs are joint positions (T, J, 3), Y-up, root-relative (the frame-0 root subtracted from every joint);
`to_feature_frame` converts EDGE's Z-up output. Torch tensors are accepted and converted to float64 numpy.
"""

from __future__ import annotations

import numbers
import warnings
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
from scipy import linalg
from scipy.spatial.distance import pdist

from dpa_edge.checks import check_choice
from dpa_edge.model.skeleton import SMPL_JOINT_NAMES

__all__ = [
    "ACCELERATIONS",
    "FEATURE_SETS",
    "FOOT_CONTACT_HEIGHT",
    "FOOT_JOINT_GROUPS",
    "HIP_WIDTH",
    "HUMERUS_LENGTH",
    "MANUAL_TIME_PER_FRAME",
    "NUM_MANUAL_FEATURES",
    "REFERENCE_FRAME_TIME",
    "SHOULDER_WIDTH",
    "UP_AXES",
    "acceleration_jerk_stats",
    "diversity",
    "extract_features",
    "fid",
    "foot_sliding",
    "kinetic_features",
    "manual_features",
    "to_feature_frame",
]

ACCELERATIONS = ("reference", "corrected")
"""`kinetic_features` accelerations: the references' precedence slip, or the true second difference."""
UP_AXES = ("y", "z")
"""Up axes `kinetic_features` accepts (the reference's choices)."""
FEATURE_SETS = ("aist", "paper")
"""`extract_features` sets: the AIST++ / Bailando++ features, or the reconstruction of the paper's."""
SOURCE_UP_AXES = ("y", "z")
"""Up axes `to_feature_frame` converts from."""
MANUAL_JOINT_COUNTS = (22, 24)
"""Joint counts `manual_features` accepts (SMPL order; the 22 are the 24 without lhand, rhand)."""

REFERENCE_FRAME_TIME = 1 / 60
"""The references' kinetic frame time (AIST++ is 60 fps)."""
MANUAL_TIME_PER_FRAME = 1 / 120
"""The references' manual-feature frame time, used whatever the data's rate."""
STD_EPSILON = 1e-10
"""Added to the reference std when standardising features (Bailando++)."""
SQRTM_OFFSET = 1e-5
"""Diagonal offset of the FID retry when sqrtm is not finite."""
KINETIC_SLIDING_WINDOW = 2
"""The references' sliding half-window, in frames."""
FOOT_JOINT_GROUPS = (("lankle", "rankle"), ("ltoes", "rtoes"))
"""The foot joints of `foot_sliding`, in groups that share a floor height (ankles, toes)."""
FOOT_CONTACT_HEIGHT = 0.05
"""A foot joint within this many metres of its group's lowest point in the clip is in contact (`foot_sliding`)."""

# Body constants from fixed reference points (Y-up, metres), not from the input skeleton.
_LSHOULDER_POINT = (0.199113488, 0.236807942, -0.0180702247)
_LELBOW_POINT = (0.454445392, 0.221158922, -0.0410167128)
_RSHOULDER_POINT = (-0.191692337, 0.236928746, -0.0123055102)
_LHIP_POINT = (0.0564076714, -0.323069185, 0.0109197125)
_RHIP_POINT = (-0.0624834076, -0.331302464, 0.0150412619)
HUMERUS_LENGTH = float(np.linalg.norm(np.subtract(_LSHOULDER_POINT, _LELBOW_POINT)))
"""hl of the manual features (~0.25684 m)."""
SHOULDER_WIDTH = float(np.linalg.norm(np.subtract(_LSHOULDER_POINT, _RSHOULDER_POINT)))
"""sw of the manual features (~0.39085 m)."""
HIP_WIDTH = float(np.linalg.norm(np.subtract(_LHIP_POINT, _RHIP_POINT)))
"""hw of the manual features (~0.11925 m)."""

_HL, _SW, _HW = HUMERUS_LENGTH, SHOULDER_WIDTH, HIP_WIDTH
# (primitive, points, threshold or angle range in degrees), in the references' order.
_MANUAL_FEATURES: tuple[tuple[str, tuple[str, ...], Any], ...] = (
    ("nmove", ("neck", "rhip", "lhip", "rwrist"), 1.8 * _HL),
    ("nmove", ("neck", "lhip", "rhip", "lwrist"), 1.8 * _HL),
    ("nplane", ("chest", "neck", "neck", "rwrist"), 0.2 * _HL),
    ("nplane", ("chest", "neck", "neck", "lwrist"), 0.2 * _HL),
    ("move", ("belly", "chest", "chest", "rwrist"), 1.8 * _HL),
    ("move", ("belly", "chest", "chest", "lwrist"), 1.8 * _HL),
    ("angle", ("relbow", "rshoulder", "relbow", "rwrist"), (0.0, 110.0)),
    ("angle", ("lelbow", "lshoulder", "lelbow", "lwrist"), (0.0, 110.0)),
    ("nplane", ("lshoulder", "rshoulder", "lwrist", "rwrist"), 2.5 * _SW),
    ("move", ("lwrist", "rwrist", "rwrist", "lwrist"), 1.4 * _HL),
    ("move", ("rwrist", "root", "lwrist", "root"), 1.4 * _HL),
    ("move", ("lwrist", "root", "rwrist", "root"), 1.4 * _HL),
    ("fast", ("rwrist",), 2.5 * _HL),
    ("fast", ("lwrist",), 2.5 * _HL),
    ("plane", ("root", "lhip", "ltoes", "rankle"), 0.38 * _HL),
    ("plane", ("root", "rhip", "rtoes", "lankle"), 0.38 * _HL),
    ("nplane", ("zero", "y_unit", "y_min", "rankle"), 1.2 * _HL),
    ("nplane", ("zero", "y_unit", "y_min", "lankle"), 1.2 * _HL),
    ("nplane", ("lhip", "rhip", "lankle", "rankle"), 2.1 * _HW),
    ("angle", ("rknee", "rhip", "rknee", "rankle"), (0.0, 110.0)),
    ("angle", ("lknee", "lhip", "lknee", "lankle"), (0.0, 110.0)),
    ("fast", ("rankle",), 2.5 * _HL),
    ("fast", ("lankle",), 2.5 * _HL),
    ("angle", ("neck", "root", "rshoulder", "relbow"), (25.0, 180.0)),
    ("angle", ("neck", "root", "lshoulder", "lelbow"), (25.0, 180.0)),
    ("angle", ("neck", "root", "rhip", "rknee"), (50.0, 180.0)),
    ("angle", ("neck", "root", "lhip", "lknee"), (50.0, 180.0)),
    ("plane", ("rankle", "neck", "lankle", "root"), 0.5 * _HL),
    ("angle", ("neck", "root", "zero", "y_unit"), (70.0, 110.0)),
    ("nplane", ("zero", "minus_y_unit", "y_min", "rwrist"), -1.2 * _HL),
    ("nplane", ("zero", "minus_y_unit", "y_min", "lwrist"), -1.2 * _HL),
    ("fast", ("root",), 2.3 * _HL),
)
NUM_MANUAL_FEATURES = len(_MANUAL_FEATURES)
"""32 manual (geometric) features."""

_JOINT_INDEX = {name: index for index, name in enumerate(SMPL_JOINT_NAMES)}
_FIXED_POINTS = {"zero": (0.0, 0.0, 0.0), "y_unit": (0.0, 1.0, 0.0), "minus_y_unit": (0.0, -1.0, 0.0)}


# input checks


def _as_array(value: Any, name: str) -> np.ndarray:
    """`value` (array-like or torch tensor) as a finite float64 array."""
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"`{name}` must be numeric, got {type(value).__name__}") from error
    if not np.isfinite(array).all():
        raise ValueError(f"`{name}` contains NaN or infinite values")
    return array


def _as_positions(value: Any, min_frames: int, name: str = "positions") -> np.ndarray:
    """`value` as (T, J, 3) positions with at least `min_frames` frames."""
    positions = _as_array(value, name)
    if positions.ndim != 3 or positions.shape[-1] != 3 or positions.shape[1] == 0:
        raise ValueError(f"`{name}` must be (T, J, 3) joint positions, got shape {positions.shape}")
    if positions.shape[0] < min_frames:
        raise ValueError(f"`{name}` needs at least {min_frames} frames, got {positions.shape[0]}")
    return positions


def _as_features(value: Any, name: str) -> np.ndarray:
    """`value` as an (N, D) feature matrix with N >= 2."""
    features = _as_array(value, name)
    if features.ndim != 2 or features.shape[0] < 2 or features.shape[1] == 0:
        raise ValueError(f"`{name}` must be (N, D) features with N >= 2, got shape {features.shape}")
    return features


def _check_positive(value: Any, name: str) -> float:
    """`value` as a positive finite float."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0 < value < np.inf:
        raise ValueError(f"`{name}` must be a positive finite number, got {value!r}")
    return float(value)


def _check_count(value: Any, name: str, minimum: int) -> int:
    """`value` as an int >= `minimum`."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"`{name}` must be an int >= {minimum}, got {value!r}")
    return int(value)


# input conventions


def to_feature_frame(positions: Any, up: str = "z") -> np.ndarray:
    """Joint positions in the features' frame: Y-up, root-relative (frame-0 root subtracted from every joint).

    EDGE's output is Z-up: ``(x, y, z) -> (x, z, -y)`` turns it Y-up (the inverse of EDGE's Y-up -> Z-up
    ``(x, y, z) -> (x, -z, y)``). The frame rate is left as it is; pass the data's fps to the features.

    Args:
        positions: (..., T, J, 3) joint positions (numpy or torch), joint 0 the root.
        up: the input's up axis, ``"z"`` (EDGE) or ``"y"`` (only made root-relative).

    Returns:
        (..., T, J, 3) float64 positions, Y-up, with the root of frame 0 at the origin.
    """
    check_choice("up", up, SOURCE_UP_AXES)
    array = _as_array(positions, "positions")
    if array.ndim < 3 or array.shape[-1] != 3 or 0 in array.shape[-3:-1]:
        raise ValueError(f"`positions` must be (..., T, J, 3) joint positions, got shape {array.shape}")
    if up == "z":
        array = np.stack([array[..., 0], array[..., 2], -array[..., 1]], axis=-1)
    return array - array[..., :1, :1, :]


# kinetic features


def _window_sums(
    values: np.ndarray, first: int, num_frames: int, window: int
) -> tuple[np.ndarray, np.ndarray]:
    """Sums and counts of ``values[m - first]`` over valid m in [i - window, i + window], for i = 1..T-1."""
    frames = np.arange(1, num_frames)
    sums = np.zeros((num_frames - 1, *values.shape[1:]))
    counts = np.zeros(num_frames - 1)
    for offset in range(-window, window + 1):
        rows = frames + offset - first
        valid = (rows >= 0) & (rows < len(values))
        sums[valid] += values[rows[valid]]
        counts += valid
    return sums, counts


def _accelerations(positions: np.ndarray, frame_time: float, acceleration: str) -> np.ndarray:
    """Accelerations a(m), m = 1..T-2, (T-2, J, 3); ``"reference"`` keeps the slip v1 = p[m] - p[m-1]/dt."""
    after = (positions[2:] - positions[1:-1]) / frame_time
    if acceleration == "reference":
        before = positions[1:-1] - positions[:-2] / frame_time
    else:
        before = (positions[1:-1] - positions[:-2]) / frame_time
    return (after - before) / frame_time


def kinetic_features(
    positions: Any,
    frame_time: float = REFERENCE_FRAME_TIME,
    up_axis: str = "y",
    acceleration: str = "reference",
    sliding_window: int = KINETIC_SLIDING_WINDOW,
) -> np.ndarray:
    """Kinetic features of the AIST++ API / Bailando++ (FID_k): per joint ``[h, v, e]``, interleaved.

    With ``u(i)`` the mean frame difference over the valid frames of a window of +-`sliding_window` around
    frame i, divided by `frame_time`: ``h = sum_i |u_horizontal(i)|^2 / (T-1)``, ``v = sum_i u_up(i)^2 /
    (T-1)``, ``e = sum_i |mean of a(m) over the window| / (T-1)`` for i = 1..T-1. Called bare it equals the
    reference. The reference acceleration depends on absolute positions (its slip), so a joint at rest has
    ``e = 0`` only at the origin: feed root-relative positions (`to_feature_frame`), as the references do.

    Args:
        positions: (T, J, 3) joint positions, T >= 3 (numpy or torch).
        frame_time: seconds per frame; defaults to the references' 1/60 (pass 1 / the data's fps otherwise).
        up_axis: the vertical axis, ``"y"`` (default) or ``"z"``; the other two are horizontal.
        acceleration: ``"reference"`` (default, the published numbers' slip) or ``"corrected"``.
        sliding_window: half-width of the averaging window in frames; defaults to the references' 2.

    Returns:
        (3J,) float64 array ``[h_0, v_0, e_0, h_1, ...]``.
    """
    check_choice("up_axis", up_axis, UP_AXES)
    check_choice("acceleration", acceleration, ACCELERATIONS)
    frame_time = _check_positive(frame_time, "frame_time")
    window = _check_count(sliding_window, "sliding_window", 0)
    positions = _as_positions(positions, min_frames=3)
    num_frames = positions.shape[0]
    up = UP_AXES.index(up_axis) + 1
    horizontal = [axis for axis in range(3) if axis != up]

    sums, counts = _window_sums(positions[1:] - positions[:-1], 1, num_frames, window)
    velocity = sums / (counts * frame_time)[:, None, None]
    h = (np.linalg.norm(velocity[..., horizontal], axis=-1) ** 2).sum(axis=0) / (num_frames - 1)
    v = (np.linalg.norm(velocity[..., [up]], axis=-1) ** 2).sum(axis=0) / (num_frames - 1)

    accelerations = _accelerations(positions, frame_time, acceleration)
    sums, counts = _window_sums(accelerations, 1, num_frames, window)
    e = np.linalg.norm(sums / counts[:, None, None], axis=-1).sum(axis=0) / (num_frames - 1)
    return np.stack([h, v, e], axis=-1).reshape(-1)


# manual (geometric) features

_Points = list[np.ndarray]


def _project(vectors: np.ndarray, onto: np.ndarray) -> np.ndarray:
    """Row-wise ``vectors . onto / |onto|`` over the last axis."""
    return np.einsum("...c,...c->...", vectors, onto) / np.linalg.norm(onto, axis=-1)


def _plane(now: _Points, before: _Points, threshold: float) -> np.ndarray:
    """Signed distance of p from the plane through (j1, j2, j3), normal (j3 - j1) x (j2 - j1), > threshold."""
    j1, j2, j3, p = now
    return _project(p - j1, np.cross(j3 - j1, j2 - j1)) > threshold


def _nplane(now: _Points, before: _Points, threshold: float) -> np.ndarray:
    """Distance of p from the plane through a with normal n2 - n1, > threshold."""
    n1, n2, a, p = now
    return _project(p - a, n2 - n1) > threshold


def _angle(now: _Points, before: _Points, bounds: tuple[float, float]) -> np.ndarray:
    """The angle between j2 - j1 and k2 - k1 lies strictly inside `bounds` (degrees)."""
    j1, j2, k1, k2 = now
    j, k = j2 - j1, k2 - k1
    cosine = np.einsum("...c,...c->...", j, k) / (np.linalg.norm(j, axis=-1) * np.linalg.norm(k, axis=-1))
    angle = np.degrees(np.arccos(cosine))
    return (bounds[0] < angle) & (angle < bounds[1])


def _fast(now: _Points, before: _Points, threshold: float) -> np.ndarray:
    """Speed of p at 1/120 s per frame > threshold."""
    return np.linalg.norm(now[0] - before[0], axis=-1) / MANUAL_TIME_PER_FRAME > threshold


def _move(now: _Points, before: _Points, threshold: float) -> np.ndarray:
    """Velocity of j3 relative to j1 along j2 - j1 > threshold; the 4th point is ignored (reference quirk)."""
    j1, j2, j3, _ = now
    velocity = (j3 - j1) - (before[2] - before[0])
    return _project(velocity, j2 - j1) / MANUAL_TIME_PER_FRAME > threshold


def _nmove(now: _Points, before: _Points, threshold: float) -> np.ndarray:
    """Velocity of j4 relative to j1 along the normal (j3 - j1) x (j2 - j1) > threshold."""
    j1, j2, j3, j4 = now
    velocity = (j4 - j1) - (before[3] - before[0])
    return _project(velocity, np.cross(j3 - j1, j2 - j1)) / MANUAL_TIME_PER_FRAME > threshold


_PRIMITIVES: dict[str, Callable[[_Points, _Points, Any], np.ndarray]] = {
    "plane": _plane,
    "nplane": _nplane,
    "angle": _angle,
    "fast": _fast,
    "move": _move,
    "nmove": _nmove,
}


def _point(frames: np.ndarray, name: str) -> np.ndarray:
    """Joint or virtual point `name` in each frame of (..., F, J, 3), as (..., F, 3); y_min is over the given joints."""
    if name in _FIXED_POINTS:
        return np.broadcast_to(np.asarray(_FIXED_POINTS[name]), frames.shape[:-2] + (3,))
    if name == "y_min":
        lowest = frames[..., 1].min(axis=-1)
        return np.stack([np.zeros_like(lowest), lowest, np.zeros_like(lowest)], axis=-1)
    return frames[..., _JOINT_INDEX[name], :]


def manual_features(positions: Any) -> np.ndarray:
    """The 32 geometric (manual) features of the AIST++ API / Bailando++ (FID_m), averaged over frames.

    Each feature is a boolean relation between joints in frame i (velocities against frame i-1, at 1/120 s
    per frame whatever the data's rate), for i = 1..T-1; the result is the fraction of frames where it holds.
    Thresholds scale the fixed body constants `HUMERUS_LENGTH`, `SHOULDER_WIDTH`, `HIP_WIDTH`. 22 joints
    work as they are: every feature uses joints among the first 22 (SMPL order), and only the virtual
    lowest point ``y_min`` (the minimum y over the given joints) can differ, when a hand is the lowest joint.

    Args:
        positions: (T, J, 3) joint positions, Y-up, root-relative, J = 24 or 22 (SMPL order), T >= 2.

    Returns:
        (32,) float64 array, each in [0, 1].
    """
    return _manual_features(_check_manual_joints(_as_positions(positions, min_frames=2)))


def _check_manual_joints(positions: np.ndarray) -> np.ndarray:
    if positions.shape[-2] not in MANUAL_JOINT_COUNTS:
        raise ValueError(
            f"`positions` must have one of {MANUAL_JOINT_COUNTS} SMPL joints, got {positions.shape[-2]}"
        )
    return positions


def _manual_features(positions: np.ndarray) -> np.ndarray:
    """`manual_features` of checked (..., T, J, 3) positions, (..., 32): a batch of clips in one pass per feature."""
    current, previous = positions[..., 1:, :, :], positions[..., :-1, :, :]
    features = np.empty(current.shape[:-2] + (NUM_MANUAL_FEATURES,), dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):  # degenerate geometry is False, as in the reference
        for column, (primitive, names, threshold) in enumerate(_MANUAL_FEATURES):
            now = [_point(current, name) for name in names]
            before = [_point(previous, name) for name in names]
            features[..., column] = _PRIMITIVES[primitive](now, before, threshold)
    return features.mean(axis=-2)


# the paper's feature set (reconstruction)


def _paper_kinetic(positions: np.ndarray, fps: float) -> np.ndarray:
    """Per joint: mean, std of speed and of acceleration magnitude; std of each velocity and accel axis."""
    velocity = np.diff(positions, axis=0) * fps
    acceleration = np.diff(velocity, axis=0) * fps
    speed, magnitude = np.linalg.norm(velocity, axis=-1), np.linalg.norm(acceleration, axis=-1)
    magnitudes = np.stack([speed.mean(0), speed.std(0), magnitude.mean(0), magnitude.std(0)], axis=-1)
    return np.concatenate([magnitudes, velocity.std(0), acceleration.std(0)], axis=-1).reshape(-1)


def _paper_geometric(positions: np.ndarray) -> np.ndarray:
    """Frame means of the non-root joints relative to each frame's root, then of every pairwise distance."""
    relative = (positions[:, 1:] - positions[:, :1]).mean(axis=0).reshape(-1)
    first, second = np.triu_indices(positions.shape[1], k=1)
    distances = np.linalg.norm(positions[:, first] - positions[:, second], axis=-1).mean(axis=0)
    return np.concatenate([relative, distances])


def _clip_features(
    positions: np.ndarray, feature_set: str, fps: float, acceleration: str
) -> tuple[np.ndarray, np.ndarray | None]:
    """(kinetic, geometric) features of one (T, J, 3) clip; ``"aist"``'s geometric: None (`_manual_features`)."""
    if feature_set == "aist":
        return kinetic_features(positions, frame_time=1 / fps, acceleration=acceleration), None
    if positions.shape[1] < 2:
        raise ValueError(
            f"`positions` needs at least 2 joints for pairwise distances, got {positions.shape[1]}"
        )
    return _paper_kinetic(positions, fps), _paper_geometric(positions)


def extract_features(
    positions: Any, feature_set: str = "aist", *, fps: float, acceleration: str = "reference"
) -> tuple[np.ndarray, np.ndarray]:
    """Kinetic (FID_k) and geometric (FID_m) features of one clip or a batch of equal-length clips.

    ``"aist"``: `kinetic_features` at ``frame_time = 1 / fps`` (``fps=60`` is the references' setting) and
    `manual_features`: 3J and 32 dimensions. ``"paper"``, a reconstruction of M-DPA's features (the paper
    gives no formulas; its GT diversities need more dimensions than 72 and 32), from finite differences at
    `fps`. Kinetic, 10 per joint: mean and std of the speed and of the acceleration magnitude, std of each
    velocity and acceleration axis. Geometric: frame means of the non-root joints relative to each frame's
    root (3(J-1)) and of all J(J-1)/2 pairwise joint distances (J=24: 240 and 345; J=22: 220 and 294).

    Args:
        positions: (T, J, 3) or (N, T, J, 3) joint positions, Y-up, root-relative (`to_feature_frame`).
        feature_set: ``"aist"`` (default, the references') or ``"paper"`` (the reconstruction).
        fps: the data's frame rate.
        acceleration: the ``"aist"`` kinetic acceleration, ``"reference"`` (default) or ``"corrected"``.

    Returns:
        ``(kinetic, geometric)``: (D_k,) and (D_m,) for one clip, (N, D_k) and (N, D_m) for a batch.
    """
    check_choice("feature_set", feature_set, FEATURE_SETS)
    check_choice("acceleration", acceleration, ACCELERATIONS)
    fps = _check_positive(fps, "fps")
    array = _as_array(positions, "positions")
    if array.ndim not in (3, 4) or len(array) == 0:
        raise ValueError(f"`positions` must be (T, J, 3) or (N, T, J, 3), got shape {array.shape}")
    clips = [_as_positions(clip, min_frames=3) for clip in (array[None] if array.ndim == 3 else array)]
    pairs = [_clip_features(clip, feature_set, fps, acceleration) for clip in clips]
    kinetic = np.stack([k for k, _ in pairs])
    if feature_set == "aist":
        geometric = _manual_features(_check_manual_joints(np.stack(clips)))
    else:
        geometric = np.stack([m for _, m in pairs])
    return (kinetic[0], geometric[0]) if array.ndim == 3 else (kinetic, geometric)


# distribution metrics


def _standardise(features: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """`features` standardised by the reference mean and population std (+1e-10)."""
    return (features - reference.mean(axis=0)) / (reference.std(axis=0) + STD_EPSILON)


def _check_same_width(first: np.ndarray, second: np.ndarray, names: tuple[str, str]) -> None:
    """Refuse feature matrices of different widths."""
    if first.shape[1] != second.shape[1]:
        raise ValueError(
            f"`{names[0]}` and `{names[1]}` must have the same feature width, got {first.shape[1]} and "
            f"{second.shape[1]}"
        )


def fid_sample_problem(num_first: int, num_second: int, num_features: int) -> str | None:
    """Why a FID of these set sizes is not defined, or None: each set needs more samples than feature dimensions.

    N samples give a covariance of rank at most N - 1, so with N <= D it is singular and the Frechet distance of
    the Gaussians fit to them is not a number (scipy's sqrtm meets a singular matrix).
    """
    smallest = min(num_first, num_second)
    if smallest > num_features:
        return None
    return (f"FID needs more samples than its {num_features} feature dimensions, got {smallest} (a covariance of "
            f"{smallest} samples is singular)")


def _frechet_distance(first: np.ndarray, second: np.ndarray) -> float:
    """Frechet distance of Gaussians fit to two (N, D) sets (N-1 covariances), with the references' retry."""
    mean_difference = first.mean(axis=0) - second.mean(axis=0)
    cov_first = np.atleast_2d(np.cov(first, rowvar=False))
    cov_second = np.atleast_2d(np.cov(second, rowvar=False))
    with warnings.catch_warnings():  # a near-singular product: the references' retry below decides, silently
        warnings.simplefilter("ignore", linalg.LinAlgWarning)
        covmean = linalg.sqrtm(cov_first @ cov_second)
        if not np.isfinite(covmean).all():
            offset = np.eye(len(cov_first)) * SQRTM_OFFSET
            covmean = linalg.sqrtm((cov_first + offset) @ (cov_second + offset))
    trace = np.trace(cov_first) + np.trace(cov_second) - 2 * np.trace(np.real(covmean))
    return float(mean_difference @ mean_difference + trace)


def fid(gt_features: Any, pred_features: Any) -> float:
    """Frechet distance between generated and ground-truth features, both standardised by the GT statistics.

    ``|mu_pred - mu_gt|^2 + tr S_pred + tr S_gt - 2 tr sqrtm(S_pred S_gt)`` with N-1 covariances and scipy's
    sqrtm, retried with 1e-5 I added to both covariances if not finite; the real part is kept (Bailando++).
    The result can be slightly negative (~-1e-12) for identical sets. With no more samples than feature dimensions
    in either set their covariance is singular and the number means nothing (`fid_sample_problem`); it is still
    computed the references' way, without scipy's warning, and `dpa-motion compare` reports it as n/a.

    Args:
        gt_features: (N, D) ground-truth features, N >= 2; their mean and population std standardise both.
        pred_features: (M, D) generated features, M >= 2.

    Returns:
        The FID as a float.
    """
    gt = _as_features(gt_features, "gt_features")
    pred = _as_features(pred_features, "pred_features")
    _check_same_width(gt, pred, ("gt_features", "pred_features"))
    return _frechet_distance(_standardise(pred, gt), _standardise(gt, gt))


def diversity(
    features: Any, reference_features: Any, *, num_pairs: int | None = None, seed: int = 0
) -> float:
    """Mean Euclidean distance between pairs of features standardised by the reference statistics.

    By default over all pairs i < j (Bailando++); with `num_pairs`, over that many pairs drawn uniformly
    with replacement among the pairs of distinct samples (the paper's "randomly sampled pairs"), seeded.

    Args:
        features: (N, D) features, N >= 2.
        reference_features: (R, D) features whose mean and population std standardise, R >= 2 (the GT).
        num_pairs: ``None`` (default) for all N(N-1)/2 pairs, else the number of sampled pairs (>= 1).
        seed: seed of the pair sampler (used with `num_pairs`).

    Returns:
        The diversity as a float.
    """
    values = _as_features(features, "features")
    reference = _as_features(reference_features, "reference_features")
    _check_same_width(values, reference, ("features", "reference_features"))
    standardised = _standardise(values, reference)
    if num_pairs is None:
        return float(pdist(standardised).mean())
    num_pairs = _check_count(num_pairs, "num_pairs", 1)
    rng = np.random.default_rng(_check_count(seed, "seed", 0))
    first = rng.integers(0, len(values), size=num_pairs)
    second = (first + rng.integers(1, len(values), size=num_pairs)) % len(values)
    return float(np.linalg.norm(standardised[first] - standardised[second], axis=-1).mean())


# motion dynamics (paper section 6.1)


def acceleration_jerk_stats(clips: Iterable[Any], fps: float) -> dict[str, float]:
    """Mean and variance of per-joint acceleration and jerk magnitudes over all joints, frames and clips.

    Finite differences at the data's rate: ``a = diff(p, 2) * fps^2``, ``j = diff(p, 3) * fps^3``; each
    joint's magnitude per frame, pooled over every clip (population variance).

    Args:
        clips: (T, J, 3) joint positions per clip (a list, or an (N, T, J, 3) array), T >= 4.
        fps: the data's frame rate.

    Returns:
        ``{"accel_mean", "accel_var", "jerk_mean", "jerk_var"}`` as floats.
    """
    fps = _check_positive(fps, "fps")
    accelerations, jerks = [], []
    for index, clip in enumerate(clips):
        positions = _as_positions(clip, min_frames=4, name=f"clips[{index}]")
        acceleration = np.diff(positions, n=2, axis=0) * fps**2
        accelerations.append(np.linalg.norm(acceleration, axis=-1).reshape(-1))
        jerks.append(np.linalg.norm(np.diff(acceleration, axis=0) * fps, axis=-1).reshape(-1))
    if not accelerations:
        raise ValueError("`clips` must hold at least one clip")
    accel, jerk = np.concatenate(accelerations), np.concatenate(jerks)
    return {
        "accel_mean": float(accel.mean()),
        "accel_var": float(accel.var()),
        "jerk_mean": float(jerk.mean()),
        "jerk_var": float(jerk.var()),
    }


def foot_sliding(clips: Any, fps: float, up: str = "z",
                 contact_height: float = FOOT_CONTACT_HEIGHT) -> dict[str, float]:
    """Foot sliding: the horizontal speed of the foot joints while they are in contact, pooled over the clips.

    A foot joint (`FOOT_JOINT_GROUPS`: the ankles, the toes) is in contact at frame t when its height is within
    `contact_height` of the lowest height of its group (both ankles, or both toes) over the clip's frames: the
    clip's own floor, so that a motion floating or sunk as a whole is measured alike. A frame pair (t, t + 1) in
    which the joint is in contact at both frames contributes its horizontal displacement times fps. Real motion
    slides little (a planted foot does not move); a generated one that skates scores high.

    Args:
        clips: (N, T, J, 3) absolute joint positions in metres, SMPL joint order (J = 22 or 24), T >= 2.
        fps: the frame rate.
        up: the up axis, ``"z"`` (EDGE's output) or ``"y"``.
        contact_height: the contact threshold in metres (default `FOOT_CONTACT_HEIGHT`).

    Returns:
        ``{"foot_sliding": mean speed in m/s over the contact pairs (NaN if none), "foot_contact_fraction": the
        fraction of (joint, frame pair) entries in contact}``.

    Raises:
        ValueError: not (N, T, J, 3) positions with T >= 2 and J in `MANUAL_JOINT_COUNTS`, a bad up axis,
            fps or threshold.
    """
    check_choice("up", up, UP_AXES)
    fps = _check_positive(fps, "fps")
    contact_height = _check_positive(contact_height, "contact_height")
    array = _as_array(clips, "clips")
    if array.ndim != 4 or array.shape[-1] != 3 or array.shape[1] < 2 or array.shape[2] not in MANUAL_JOINT_COUNTS:
        raise ValueError(f"`clips` must be (N, T, J, 3) joint positions with T >= 2 frames and J in "
                         f"{MANUAL_JOINT_COUNTS} (SMPL order), got shape {array.shape}")
    vertical = 2 if up == "z" else 1
    horizontal = [axis for axis in range(3) if axis != vertical]
    speeds, contacts = [], []
    for group in FOOT_JOINT_GROUPS:
        feet = array[:, :, [_JOINT_INDEX[name] for name in group]]  # (N, T, G, 3)
        height = feet[..., vertical]
        floor = height.min(axis=(1, 2), keepdims=True)  # the group's lowest point in each clip
        touching = height - floor < contact_height  # (N, T, G)
        both = touching[:, 1:] & touching[:, :-1]  # (N, T-1, G)
        step = np.linalg.norm(np.diff(feet[..., horizontal], axis=1), axis=-1) * fps  # (N, T-1, G)
        speeds.append(step[both])
        contacts.append(both.reshape(-1))
    speed, contact = np.concatenate(speeds), np.concatenate(contacts)
    return {"foot_sliding": float(speed.mean()) if len(speed) else float("nan"),
            "foot_contact_fraction": float(contact.mean())}
