"""Continuing a given motion: read a clip, hold its last frames as known frames, continue its root path.

A clip is read from (`CLIP_EXTENSIONS`):

- ``.npz`` in this adapter's export layout (`dpa_edge.io.export.write_npz`): ``rotations`` (T, J, 3, 3) local,
  Z-up, ``root`` (T, 3) and ``fps``; read without pickle.
- ``.pkl`` with ``smpl_poses`` (T, 72) axis-angle and ``smpl_trans`` (T, 3), through the restricted
  unpickler of `dpa_edge.data.loaders` (plain containers and numpy arrays only). With
  ``smpl_scaling`` it is AIST++'s raw motion (Y-up, 60 fps, root ``smpl_trans / smpl_scaling``, as EDGE reads
  it); without, EDGE's and this adapter's output (Z-up, 30 fps).
- ``.bvh`` on the SMPL skeleton (22 or 24 joints by SMPL's names, end sites allowed; `dpa_edge.data.bvh`),
  Y-up as BVH players and this adapter's exporter have it; its unit is the power of ten that brings its rest
  offsets closest to SMPL's (metres, centimetres, ...).

A file that is not such a clip (empty, truncated, another format, a missing key, a wrong shape, no frames,
NaN or infinite values, matrices that are not rotations) is refused with `dpa_edge.io.readers.MotionFileError`
naming the file and the problem.

Clips at another frame rate are resampled to 30 fps (`dpa_edge.data.resample`). The clip's last ``L`` frames
(all of them when shorter, at least 2) become the known frames 0..n-1 of the sequence, so segment 0 starts
with them and generation continues where the clip ends (`dpa_guidance.known`). They enter the model's space
through its normaliser: a root-velocity normaliser turns the horizontal root into per-frame displacement (the
last known frame repeats the step before it), an absolute-root model sees the clip where it is (training
windows are not re-centred either). Values outside the normaliser's range are clipped by it, so the model sees
the clip as closely as its range allows.

The model's final estimate of the known frames differs from the clip, and the generated frames continue that
estimate, so setting the known frames alone leaves a jump where the clip ends. `clip_known_frames` therefore
asks for the core's residual blend over ``blend_frames`` frames (default: the sampler's overlap, L/2 = 15
frames for the shipped model; `dpa_guidance.known`): after the last step the residual clip - estimate on the
known frames fades into the first generated frames with a raised cosine, so value and velocity at the junction
continue the clip; later frames are untouched.

`continue_clip` places the decoded segments on the clip's root path: roots chained as in assembly, shifted so
that frame 0 is the clip's first known frame, and the known frames set to the clip's own features, so the
output's first n frames are the clip's last n frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch

from dpa_edge.checks import check_choice
from dpa_edge.data.bvh import read_bvh
from dpa_edge.data.loaders import AIST_FPS, aist_root_positions, safe_load_pickle
from dpa_edge.data.resample import frame_times_from_rate, resample
from dpa_edge.io.export import pad_to_smpl_24
from dpa_edge.io.readers import (
    MotionFileError,
    check_duration,
    check_rotations,
    float_array,
    positive_number,
    read_npz,
    reading,
    require_keys,
)
from dpa_edge.model.assembly import chain_roots
from dpa_edge.model.representation import FPS, HORIZONTAL_ROOT_CHANNELS, MinMaxNormalizer, motion_to_features
from dpa_edge.model.rotations import axis_angle_to_matrix
from dpa_edge.model.skeleton import SMPL_24, y_up_to_z_up
from dpa_guidance import KnownFrames

__all__ = [
    "CLIP_EXTENSIONS",
    "MIN_CLIP_FRAMES",
    "Clip",
    "clip_features",
    "clip_known_frames",
    "continue_clip",
    "read_clip",
]

CLIP_EXTENSIONS = (".npz", ".pkl", ".bvh")
MIN_CLIP_FRAMES = 2
"""A clip needs a next frame for its velocities and contacts."""

_SMPL_JOINT_COUNTS = (22, 24)
_END_SITE_SUFFIX = "_End"  # `dpa_edge.data.bvh` names end sites <parent>_End
_RATE_TOLERANCE = 1e-5  # a BVH's "Frame Time: 0.03333333" is 30 fps, not a rate to resample from
_NPZ = "a motion npz of dpa_edge.io.export.write_npz ('rotations' (T, J, 3, 3), 'root' (T, 3), 'fps')"
_PKL = "an SMPL motion pkl (a dict with 'smpl_poses' (T, 72) and 'smpl_trans' (T, 3))"


@dataclass(frozen=True)
class Clip:
    """A motion to continue, at 30 fps, Z-up (EDGE's frame).

    Attributes:
        rotations: (T, J, 3, 3) float32 local joint rotations, J = 22 or 24 (the root's global).
        root: (T, 3) float32 root positions, metres.
        source: the file it was read from.
    """

    rotations: torch.Tensor
    root: torch.Tensor
    source: str

    @property
    def num_frames(self) -> int:
        """The number of frames T."""
        return self.rotations.shape[0]


def read_clip(path: str | Path) -> Clip:
    """Read a clip from a ``.npz``, ``.pkl`` or ``.bvh`` file (module docstring) at 30 fps, Z-up.

    Raises:
        FileNotFoundError: no such file.
        ValueError: an unsupported extension (listing `CLIP_EXTENSIONS`).
        MotionFileError: (a ValueError) a file that is not such a clip, a clip with fewer than
            `MIN_CLIP_FRAMES` frames (after resampling) or non-finite values, naming the file.
    """
    path = Path(path)
    extension = path.suffix.lower()
    if extension not in CLIP_EXTENSIONS:
        found = repr(extension) if extension else "no extension"
        raise ValueError(f"unsupported clip file {str(path)!r} ({found}); use one of: {', '.join(CLIP_EXTENSIONS)}")
    if not path.is_file():
        raise FileNotFoundError(f"clip file not found: {path}")
    readers = {".npz": _read_npz, ".pkl": _read_pkl, ".bvh": _read_bvh}
    rotations, root, times = readers[extension](path)
    if not (torch.isfinite(rotations).all() and torch.isfinite(root).all()):
        raise MotionFileError(path, "the clip holds NaN or inf")
    check_duration(path, len(times), float(times[-1]) / max(len(times) - 1, 1))
    steps = times[1:] - times[:-1]
    if not torch.allclose(steps, torch.full_like(steps, 1 / FPS), rtol=_RATE_TOLERANCE, atol=0.0):
        with reading(path, "a clip to resample"):
            rotations, root = resample(times, rotations, root, FPS)
    if rotations.shape[0] < MIN_CLIP_FRAMES:
        raise MotionFileError(path, f"the clip has {rotations.shape[0]} frame(s) at {FPS} fps; continuing a motion "
                                    f"needs at least {MIN_CLIP_FRAMES}")  # fmt: skip
    rotations, root = rotations.float(), root.float()
    if not (torch.isfinite(rotations).all() and torch.isfinite(root).all()):
        raise MotionFileError(path, "the clip's values are too large for rotations and positions (not finite once "
                                    "converted)")  # fmt: skip
    return Clip(rotations, root, str(path))


def _read_npz(path: Path) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rotations, root and frame times of an npz in the export layout (``rotations``, ``root``, ``fps``)."""
    arrays = read_npz(path, ("rotations", "root", "fps"), _NPZ)
    rotations = float_array(path, "rotations", arrays["rotations"], (None, _SMPL_JOINT_COUNTS, 3, 3))
    root = float_array(path, "root", arrays["root"], (len(rotations), 3))
    fps = positive_number(path, "fps", arrays["fps"], "frame rate")
    check_rotations(path, "rotations", rotations)
    return torch.from_numpy(rotations), torch.from_numpy(root), frame_times_from_rate(len(rotations), fps)


def _read_pkl(path: Path) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rotations, root and frame times of an AIST++ (``smpl_scaling``: Y-up, 60 fps) or EDGE pkl (Z-up, 30 fps)."""
    data = safe_load_pickle(path)
    if not isinstance(data, dict):
        raise MotionFileError(path, f"it holds a {type(data).__name__}, not {_PKL}")
    require_keys(path, data, ("smpl_poses", "smpl_trans"), _PKL)
    poses = float_array(path, "smpl_poses", data["smpl_poses"], (None, 3 * SMPL_24.num_joints))
    if "smpl_scaling" in data:  # AIST++'s raw motion
        root, fps = aist_root_positions(data, path), AIST_FPS
    else:
        root, fps = data["smpl_trans"], FPS
    root = float_array(path, "smpl_trans", root, (len(poses), 3))
    rotations = axis_angle_to_matrix(torch.from_numpy(poses).reshape(len(poses), SMPL_24.num_joints, 3))
    root = torch.from_numpy(root)
    if fps == AIST_FPS:
        rotations, root = y_up_to_z_up(rotations, root)
    return rotations, root, frame_times_from_rate(rotations.shape[0], fps)


def _read_bvh(path: Path) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rotations (SMPL order), root (metres) and frame times of a Y-up BVH on the SMPL skeleton."""
    motion = read_bvh(path, unit_scale=1.0)
    names = motion.skeleton.names
    joints = [j for j, name in enumerate(names) if not name.endswith(_END_SITE_SUFFIX)]
    smpl = SMPL_24.subset(len(joints)) if len(joints) in _SMPL_JOINT_COUNTS else None
    if smpl is None or sorted(names[j] for j in joints) != sorted(smpl.names):
        got = ", ".join(names[j][:40] for j in joints[:30]) + (", ..." if len(joints) > 30 else "")
        raise MotionFileError(path, f"not a BVH on the SMPL skeleton: its joints must be SMPL's 22 or 24, named "
                                    f"{', '.join(SMPL_24.names)}; got {len(joints)}: {got}")  # fmt: skip
    order = [names.index(name) for name in smpl.names]
    file_offsets = torch.tensor([motion.skeleton.offsets[j] for j in order[1:]], dtype=torch.float64)
    smpl_offsets = smpl.offsets_tensor(torch.float64)[1:]
    ratio = float(smpl_offsets.norm(dim=-1).sum() / file_offsets.norm(dim=-1).sum().clamp_min(1e-12))
    unit = 10.0 ** round(math.log10(ratio))  # metres per file unit: 1 for metres, 0.01 for centimetres
    rotations, root = y_up_to_z_up(motion.local_rotations[:, order], motion.root_positions * unit)
    return rotations, root, motion.frame_times


def clip_features(clip: Clip, num_joints: int, frames: int) -> torch.Tensor:
    """The unnormalised features (n, 4 + 3 + 6J) of the clip's last ``n = min(frames, T)`` frames on J joints.

    A 22-joint clip gets identity hands for a 24-joint model, a 24-joint clip loses them for a 22-joint one.
    """
    check_choice("num_joints", num_joints, _SMPL_JOINT_COUNTS)  # SMPL's
    if int(frames) < MIN_CLIP_FRAMES:
        raise ValueError(f"`frames` must be >= {MIN_CLIP_FRAMES}, got {frames}")
    rotations, root = clip.rotations[-int(frames):], clip.root[-int(frames):]
    if rotations.shape[1] < num_joints:
        rotations = pad_to_smpl_24(rotations)
    return motion_to_features(rotations[:, :num_joints], root)


def clip_known_frames(features: torch.Tensor, normalizer: MinMaxNormalizer, num_segments: int,
                      segment_length: int, overlap: int, blend_frames: int | None = None) -> KnownFrames:
    """The clip's features (n, C) as known frames 0..n-1 of the sequence, in the model's normalised space.

    ``blend_frames``: the residual blend into the generated frames after the clip (`dpa_guidance.KnownFrames`);
    None (default): ``overlap`` frames, 0: none (the known frames are only set).
    """
    if features.dim() != 2 or not MIN_CLIP_FRAMES <= features.shape[0] <= segment_length:
        raise ValueError(f"`features` must be (frames, channels) with {MIN_CLIP_FRAMES} to {segment_length} frames, "
                         f"got {tuple(features.shape)}")
    values = normalizer.normalize(features)
    blend = int(overlap) if blend_frames is None else blend_frames
    return KnownFrames.from_sequence(values[None], num_segments, segment_length, overlap, blend_frames=blend)


def continue_clip(segments: torch.Tensor, features: torch.Tensor, overlap: int) -> torch.Tensor:
    """Unnormalised segments (K, L, C) placed on the clip's root path, their first n frames the clip's features.

    Roots are chained (`dpa_edge.model.assembly.chain_roots`) and shifted horizontally so that frame 0 is the clip's
    first known frame; then every segment's copy of the known frames 0..n-1 takes ``features`` (n, C) exactly.
    `dpa_edge.model.assembly.assemble_motion` leaves the result's chaining as it is.
    """
    K, L = segments.shape[:2]
    if features.dim() != 2 or features.shape[1] != segments.shape[2] or features.shape[0] > L:
        raise ValueError(f"`features` must be (n <= {L}, {segments.shape[2]}), got {tuple(features.shape)}")
    rc = list(HORIZONTAL_ROOT_CHANNELS)
    out = chain_roots(segments, overlap)
    out[..., rc] += features[0, rc] - out[0, 0, rc]
    hop = L - overlap
    for k in range(K):
        first = k * hop  # the sequence frame of segment k's frame 0
        if first < features.shape[0]:
            out[k, : features.shape[0] - first] = features[first:]
    return out
