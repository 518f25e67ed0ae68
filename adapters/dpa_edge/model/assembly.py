"""Stitching sampled segments into one motion: the adapter's override of the core's linear cross-fade.

The core's `dpa_guidance.assemble_segments` cross-fades every feature channel linearly. Linear blends of
6D rotations are not rotations, so here the overlaps are blended per channel group, with the same fade
weight ``(i + 1) / (o + 1)`` for the incoming segment (EDGE's final assembly, FACTS.md):

- foot contacts and root translation: linear cross-fade (the core's `assemble_segments`);
- joint rotations: geodesic slerp of the decoded (Gram-Schmidt) rotation matrices.

Before blending, each segment's horizontal root is shifted so that its first frame lands on the previous
segment's frame ``L - o`` (the paper's root shift, on unnormalised roots): a root-velocity model decodes
every segment from the origin, and this places them end to end. Under hard stitching with absolute roots
the shift is zero, and the overlap frames of consecutive segments are identical, so both blends leave them
unchanged; the blends matter for segments that were not stitched.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from dpa_edge.data.resample import slerp_matrices
from dpa_edge.model.representation import FPS, HORIZONTAL_ROOT_CHANNELS, NUM_CONTACTS, ROOT_CHANNELS, split_features
from dpa_edge.model.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix
from dpa_edge.model.skeleton import forward_kinematics
from dpa_guidance import assemble_segments

__all__ = ["AssembledMotion", "assemble_motion", "chain_roots", "crossfade_rotations", "fade_weights"]


@dataclass(frozen=True)
class AssembledMotion:
    """One long motion decoded from stitched segments (Z-up, metres, SMPL joint order).

    Attributes:
        features: (T, 4 + 3 + 6J) unnormalised features ``[contacts | root | 6D]`` of the assembled motion.
        rotations: (T, J, 3, 3) local joint rotations (the root's global).
        root: (T, 3) root translation.
        joints: (T, J, 3) joint positions by forward kinematics.
        fps: frames per second.
    """

    features: torch.Tensor
    rotations: torch.Tensor
    root: torch.Tensor
    joints: torch.Tensor
    fps: int = FPS

    @property
    def num_frames(self) -> int:
        """The number of frames T."""
        return self.features.shape[0]


def fade_weights(overlap: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """The incoming segment's weight on each of the `overlap` shared frames: ``(i + 1) / (o + 1)``."""
    return torch.arange(1, overlap + 1, dtype=dtype) / (overlap + 1)


def crossfade_rotations(rotations: torch.Tensor, overlap: int) -> torch.Tensor:
    """Assemble (K, L, J, 3, 3) segment rotations into (L + (K-1)(L-o), J, 3, 3), slerping the overlaps."""
    if rotations.dim() != 5 or rotations.shape[-2:] != (3, 3):
        raise ValueError(f"`rotations` must be (segments, frames, joints, 3, 3), got {tuple(rotations.shape)}")
    length = rotations.shape[1]
    if not 0 <= overlap < length:
        raise ValueError(f"`overlap` must satisfy 0 <= overlap < segment length {length}, got {overlap}")
    weight = fade_weights(overlap, rotations.dtype)[:, None]  # (o, 1): broadcast over joints
    out = rotations[0]
    for segment in rotations[1:]:
        tail = out.shape[0] - overlap
        blended = slerp_matrices(out[tail:], segment[:overlap], weight) if overlap else segment[:0]
        out = torch.cat((out[:tail], blended, segment[overlap:]))
    return out


def chain_roots(segments: torch.Tensor, overlap: int) -> torch.Tensor:
    """Shift each segment's horizontal root (K, L, C) so that its frame 0 is the previous one's frame L - o."""
    length = segments.shape[1]
    if not 0 <= overlap < length:
        raise ValueError(f"`overlap` must satisfy 0 <= overlap < segment length {length}, got {overlap}")
    rc = list(HORIZONTAL_ROOT_CHANNELS)
    out = segments.clone()
    for k in range(1, segments.shape[0]):
        out[k, :, rc] += out[k - 1, length - overlap, rc] - out[k, 0, rc]
    return out


def assemble_motion(segments: torch.Tensor, overlap: int, fps: int = FPS) -> AssembledMotion:
    """Stitch unnormalised segment features (K, L, 4 + 3 + 6J) into one `AssembledMotion`.

    Roots are chained (`chain_roots`), contacts and root cross-faded linearly, rotations slerped (module
    docstring); FK runs once on the assembled sequence, as EDGE does.
    """
    if segments.dim() != 3:
        raise ValueError(f"`segments` must be (segments, frames, features), got {tuple(segments.shape)}")
    segments = chain_roots(segments, overlap)
    linear = assemble_segments(segments[None, ..., : NUM_CONTACTS + len(ROOT_CHANNELS)], overlap)[0]
    _, _, rotation_6d = split_features(segments)
    rotations = crossfade_rotations(rotation_6d_to_matrix(rotation_6d), overlap)
    root = linear[:, NUM_CONTACTS:]
    features = torch.cat((linear, matrix_to_rotation_6d(rotations).flatten(-2)), dim=-1)
    return AssembledMotion(features, rotations, root, forward_kinematics(rotations, root), fps)

