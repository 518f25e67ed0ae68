"""EDGE's motion features ``[4 foot contacts | 3 root position | J x 6D rotation]`` and MinMax normaliser.

Motion is Z-up (convert with `dpa_edge.model.skeleton.y_up_to_z_up` first), 30 fps, SMPL joints (24 for EDGE:
151 features; 22 for the paper: 139). Contacts are 1 where a foot joint (ankles, toes) moves less than 0.01
per frame, and always 1 on the last frame, as EDGE labels its training data.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from dpa_edge.model.folder import NORMALIZER_FILE
from dpa_edge.model.rotations import matrix_to_rotation_6d, orthonormalize_6d, rotation_6d_to_matrix
from dpa_edge.model.skeleton import Skeleton, forward_kinematics

__all__ = [
    "CONTACT_JOINTS",
    "CONTACT_THRESHOLD",
    "FPS",
    "HORIZONTAL_ROOT_CHANNELS",
    "NORMALIZER_FILENAME",
    "NUM_CONTACTS",
    "ROOT_CHANNELS",
    "MinMaxNormalizer",
    "contact_labels",
    "feature_dim",
    "features_to_motion",
    "features_to_positions",
    "motion_to_features",
    "num_joints_from_features",
    "root_positions_to_velocity",
    "root_velocity_to_positions",
    "rotation_projection",
    "sampler_root_channels",
    "split_features",
]

FPS = 30
"""Frames per second of EDGE's motion."""

CONTACT_JOINTS = (7, 8, 10, 11)
"""SMPL joints whose contacts are labelled: lankle, rankle, ltoes, rtoes."""

NUM_CONTACTS = len(CONTACT_JOINTS)

ROOT_CHANNELS = (4, 5, 6)
"""Feature channels of the root translation (x, y, z), for the core's root alignment."""

HORIZONTAL_ROOT_CHANNELS = (4, 5)
"""Feature channels of the horizontal root position (x, y; Z-up), the ones `root_velocity` re-encodes."""

CONTACT_THRESHOLD = 0.01
"""A foot joint is in contact when it moves less than this per frame (metres, at 30 fps)."""

NORMALIZER_FILENAME = NORMALIZER_FILE

_ROTATION_START = NUM_CONTACTS + len(ROOT_CHANNELS)


def feature_dim(num_joints: int) -> int:
    """Features per frame for `num_joints` joints: 4 + 3 + 6J (151 for 24, 139 for 22)."""
    return _ROTATION_START + 6 * num_joints


def num_joints_from_features(num_features: int) -> int:
    """The joint count J of a feature width 4 + 3 + 6J."""
    joints, rest = divmod(num_features - _ROTATION_START, 6)
    if rest or joints < 1:
        raise ValueError(
            f"a feature width must be {NUM_CONTACTS} + 3 + 6 * joints (151 for 24 joints, 139 for 22), "
            f"got {num_features}"
        )
    return joints


def contact_labels(positions: torch.Tensor, threshold: float = CONTACT_THRESHOLD) -> torch.Tensor:
    """EDGE's foot contacts from joint positions (..., T, J, 3): (..., T, 4) in {0, 1}, the input's dtype.

    Frame t is in contact when ``||p[t+1] - p[t]|| < threshold`` for that joint; the last frame always is.
    """
    if positions.dim() < 3 or positions.shape[-1] != 3 or positions.shape[-2] <= max(CONTACT_JOINTS):
        raise ValueError(f"`positions` must be (..., frames, joints >= 12, 3), got {tuple(positions.shape)}")
    feet = positions[..., CONTACT_JOINTS, :]
    speed = torch.zeros(feet.shape[:-1], dtype=positions.dtype, device=positions.device)
    speed[..., :-1, :] = torch.linalg.vector_norm(feet[..., 1:, :, :] - feet[..., :-1, :, :], dim=-1)
    return (speed < threshold).to(positions.dtype)


def motion_to_features(
    local_rotations: torch.Tensor, root_positions: torch.Tensor, skeleton: Skeleton | None = None
) -> torch.Tensor:
    """Encode Z-up motion as EDGE's per-frame features ``[contacts | root | 6D rotations]``.

    Args:
        local_rotations: (..., T, J, 3, 3) local joint rotations (root global), Z-up.
        root_positions: (..., T, 3) root positions, Z-up, metres.
        skeleton: the tree for the contact labels' FK; ``None`` infers SMPL_22 / SMPL_24 from J.

    Returns:
        (..., T, 4 + 3 + 6J) features.
    """
    positions = forward_kinematics(local_rotations, root_positions, skeleton)
    contacts = contact_labels(positions)
    rotations = matrix_to_rotation_6d(local_rotations).flatten(-2)
    return torch.cat((contacts, root_positions, rotations), dim=-1)


def split_features(features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Split features (..., 4 + 3 + 6J) into contacts (..., 4), root (..., 3) and 6D rotations (..., J, 6)."""
    if features.dim() < 1:
        raise ValueError("`features` must have a feature axis, got a scalar")
    joints = num_joints_from_features(features.shape[-1])
    contacts = features[..., :NUM_CONTACTS]
    root = features[..., NUM_CONTACTS:_ROTATION_START]
    return contacts, root, features[..., _ROTATION_START:].unflatten(-1, (joints, 6))


def features_to_motion(features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Decode features (..., T, 4 + 3 + 6J) to local rotations (..., T, J, 3, 3) and root (..., T, 3).

    The 6D part goes through Gram-Schmidt, so any (e.g. sampled) feature vector gives proper rotations.
    """
    _, root, rotation_6d = split_features(features)
    return rotation_6d_to_matrix(rotation_6d), root


def features_to_positions(features: torch.Tensor, skeleton: Skeleton | None = None) -> torch.Tensor:
    """Joint positions (..., T, J, 3) of features (..., T, 4 + 3 + 6J) by forward kinematics."""
    local_rotations, root = features_to_motion(features)
    return forward_kinematics(local_rotations, root, skeleton)


def root_positions_to_velocity(features: torch.Tensor) -> torch.Tensor:
    """Features (..., T, C) with the horizontal root as per-frame displacement ``p[t+1] - p[t]``.

    The last frame repeats the one before (it has no next frame). The inverse is
    `root_velocity_to_positions`, up to the window's starting position, which it puts at the origin.
    """
    _check_frames(features)
    rc = list(HORIZONTAL_ROOT_CHANNELS)
    out = features.clone()
    step = features[..., 1:, rc] - features[..., :-1, rc]
    out[..., :-1, rc] = step
    out[..., -1, rc] = step[..., -1, :]
    return out


def root_velocity_to_positions(features: torch.Tensor) -> torch.Tensor:
    """Integrate the horizontal root displacements of (..., T, C) back to positions starting at the origin."""
    _check_frames(features)
    rc = list(HORIZONTAL_ROOT_CHANNELS)
    out = features.clone()
    out[..., :1, rc] = 0.0
    out[..., 1:, rc] = features[..., :-1, rc].cumsum(dim=-2)
    return out


def _check_frames(features: torch.Tensor) -> None:
    if features.dim() < 2 or features.shape[-2] < 2 or features.shape[-1] <= max(HORIZONTAL_ROOT_CHANNELS):
        raise ValueError(
            f"root velocities need (..., frames >= 2, features) with the root at channels "
            f"{HORIZONTAL_ROOT_CHANNELS}, got {tuple(features.shape)}"
        )


def rotation_projection(normalizer: MinMaxNormalizer) -> Callable[[torch.Tensor], torch.Tensor]:
    """The sampler's ``denoised_fn`` for features in the model's space: 6D rotations made proper rotations.

    A network's 6D output is two arbitrary 3-vectors; decoding goes through Gram-Schmidt
    (`rotation_6d_to_matrix`), which is ill-conditioned where the rows are short or nearly parallel: there a
    small change of the estimate turns a joint by a large angle in one frame (a spike of jerk). Projecting the
    x0 estimate at every step onto 6D vectors of proper rotations (unit, orthogonal rows: the training data's)
    keeps the state on that set, as EDGE's clamp of x0 to the normaliser's range keeps it in range. Per frame
    (the stitched overlaps stay identical); the contacts and the root are left as they are.
    """
    start = NUM_CONTACTS + len(ROOT_CHANNELS)
    lo, hi = normalizer.feature_range

    def project(x: torch.Tensor) -> torch.Tensor:
        scale = normalizer.scale[start:].to(x)
        offset = normalizer.offset[start:].to(x)
        rotations = (x[..., start:].clamp(lo, hi) - offset) / scale  # unnormalised, as `unnormalize` does
        rotations = orthonormalize_6d(rotations.unflatten(-1, (-1, 6))).flatten(-2)
        rotations = rotations * scale + offset
        if normalizer.clip:
            rotations = rotations.clamp(lo, hi)
        return torch.cat((x[..., :start], rotations), dim=-1)

    return project


def sampler_root_channels(normalizer: MinMaxNormalizer) -> tuple[int, ...]:
    """The `root_channels` to give the core's sampler: the root position channels, or none for velocities.

    The core's root alignment compares overlap windows relative to their first frame; velocity channels
    are already translation-free and must be compared as they are.
    """
    return () if normalizer.root_velocity else ROOT_CHANNELS


@dataclass(frozen=True)
class MinMaxNormalizer:
    """EDGE's per-channel MinMax normaliser to [-1, 1]: ``normalize(x) = clip(x * scale + offset)``.

    The statistics come from `fit` on the training split only (or from an EDGE checkpoint). `unnormalize`
    clips to the range first, then inverts: ``(clip(x) - offset) / scale``, EDGE's exact semantics.

    With `root_velocity` (not EDGE's) the model's space holds the horizontal root as per-frame displacement
    (`root_positions_to_velocity`), so every window is translation-free: a window starting anywhere looks
    the same, the root's range is a step's instead of the whole capture area's, and overlapping segments
    that share frames share velocities. `normalize` and `unnormalize` then take windows (..., T >= 2, C)
    of ordinary features and `unnormalize` returns roots that start at the origin.

    Attributes:
        scale: (C,) ``(hi - lo) / (data_max - data_min)`` (a zero range counts as 1), EDGE's ``scale_``.
        offset: (C,) ``lo - data_min * scale``, EDGE's ``min_``.
        data_min: (C,) per-channel minimum of the fitted data.
        data_max: (C,) per-channel maximum of the fitted data.
        feature_range: the target range (lo, hi), (-1, 1) in EDGE.
        clip: whether `normalize` clips its output to the range (EDGE: True).
        root_velocity: whether the horizontal root is encoded as velocity in the model's space (EDGE: False).
    """

    scale: torch.Tensor
    offset: torch.Tensor
    data_min: torch.Tensor
    data_max: torch.Tensor
    feature_range: tuple[float, float] = (-1.0, 1.0)
    clip: bool = True
    root_velocity: bool = False

    def __post_init__(self) -> None:
        channels = self.scale.shape
        for name in ("offset", "data_min", "data_max"):
            if getattr(self, name).shape != channels or len(channels) != 1:
                raise ValueError(
                    f"`scale` and `{name}` must both be (channels,), got {tuple(channels)} and "
                    f"{tuple(getattr(self, name).shape)}"
                )
        lo, hi = self.feature_range
        if not lo < hi:
            raise ValueError(f"`feature_range` must be (lo, hi) with lo < hi, got {self.feature_range}")

    @classmethod
    def fit(
        cls, x: torch.Tensor, feature_range: tuple[float, float] = (-1.0, 1.0), clip: bool = True,
        root_velocity: bool = False,
    ) -> MinMaxNormalizer:
        """Fit per-channel statistics on data (..., C), e.g. the training windows (B, T, C)."""
        if x.dim() < 1 or x.numel() == 0:
            raise ValueError(f"`x` must be a non-empty (..., channels) tensor, got {tuple(x.shape)}")
        if root_velocity:
            x = root_positions_to_velocity(x)
        flat = x.reshape(-1, x.shape[-1])
        data_min, data_max = flat.min(dim=0).values, flat.max(dim=0).values
        data_range = data_max - data_min
        data_range = torch.where(data_range == 0, torch.ones_like(data_range), data_range)
        lo, hi = (float(v) for v in feature_range)
        scale = (hi - lo) / data_range
        return cls(scale, lo - data_min * scale, data_min, data_max, (lo, hi), clip, root_velocity)

    @property
    def num_channels(self) -> int:
        """The number of channels C."""
        return self.scale.shape[0]

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """Map data (..., C) to the feature range (clipped when `clip`); (..., T, C) with `root_velocity`."""
        if self.root_velocity:
            x = root_positions_to_velocity(x)
        y = x * self._stat(self.scale, x) + self._stat(self.offset, x)
        return y.clamp(*self.feature_range) if self.clip else y

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        """Map normalised values (..., C), clipped to the feature range first, back to data units."""
        y = x.clamp(*self.feature_range)
        y = (y - self._stat(self.offset, y)) / self._stat(self.scale, y)
        return root_velocity_to_positions(y) if self.root_velocity else y

    def _stat(self, stat: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """`stat` in the dtype and device of `x`, after checking the channel count."""
        if x.dim() < 1 or x.shape[-1] != self.num_channels:
            raise ValueError(f"`x` must be (..., {self.num_channels}), got {tuple(x.shape)}")
        return stat.to(dtype=x.dtype, device=x.device)

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write the statistics to `directory`/normalizer.safetensors and return the file's path."""
        path = Path(directory) / NORMALIZER_FILENAME
        path.parent.mkdir(parents=True, exist_ok=True)
        tensors = {name: getattr(self, name).detach().cpu().contiguous() for name in _TENSOR_FIELDS}
        metadata = {"feature_range": json.dumps(list(self.feature_range)), "clip": json.dumps(self.clip),
                    "root_velocity": json.dumps(self.root_velocity)}
        save_file(tensors, str(path), metadata=metadata)
        return path

    @classmethod
    def from_pretrained(cls, directory: str | Path) -> MinMaxNormalizer:
        """Read statistics written by `save_pretrained` from `directory`."""
        path = Path(directory) / NORMALIZER_FILENAME
        if not path.is_file():
            raise FileNotFoundError(f"no normaliser at {path}")
        with safe_open(str(path), framework="pt") as handle:
            metadata = handle.metadata() or {}
        tensors = load_file(str(path))
        missing = [name for name in _TENSOR_FIELDS if name not in tensors]
        if missing or "feature_range" not in metadata or "clip" not in metadata:
            raise ValueError(f"{path} is not a normaliser file: missing {missing or 'its metadata'}")
        lo, hi = json.loads(metadata["feature_range"])
        stats = {name: tensors[name] for name in _TENSOR_FIELDS}
        root_velocity = json.loads(metadata.get("root_velocity", "false"))  # files before it: positions
        return cls(**stats, feature_range=(lo, hi), clip=json.loads(metadata["clip"]), root_velocity=root_velocity)


_TENSOR_FIELDS = ("scale", "offset", "data_min", "data_max")
