"""Stitching: how K overlapping segments (B, K, L, *F) are made to agree on the frames they share.

Segment k holds frames ``k (L - o) .. k (L - o) + L - 1`` of the long sequence, so consecutive segments share
``o`` frames. Every stitching is one overlap-add: each segment's frames get a window weight, every frame of the
long sequence is the weighted mean of the segments that hold it, and that mean is written back to all of them
(so the overlaps are identical afterwards). The stitchings differ only in their windows (`STITCHINGS`):

- ``"copy"`` (EDGE's and the paper's): a frame belongs to the first segment that holds it; segment k's tail
  overwrites segment k+1's head. Every junction where a segment's own frames resume is a jump.
- ``"average"``: every segment that holds a frame has weight 1 (their mean).
- ``"crossfade"``: segment k's weight falls from 1 to 0 across its tail while segment k+1's rises across its head
  (``fade_in(o)``: the blend window, `BLEND_WINDOWS`); where a frame lies in a head and a tail (o > L/2) the two
  ramps multiply. A segment's weight is continuous along its frames (each ramp starts and ends one step inside
  0 and 1), so the stitched sequence is continuous wherever the segments are; ``"cosine"`` (raised cosine) also
  starts and ends with zero slope, so no velocity step is added at the overlap's boundaries.

The guidance's configuration alone chooses the stitching (``stitching=`` of `ControlEnergyGuidance` and
`ScheduleGuidance`, default `DEFAULT_STITCHING`); the sampler stitches the mixed *prediction* with it; the state
and the noise are always copied (bit-identical overlaps, unit noise variance: a blend of two independent noises
would shrink their variance).
"""

from __future__ import annotations

import functools
import math

import torch

STITCHINGS = ("copy", "average", "crossfade")
BLEND_WINDOWS = ("cosine", "linear")
DEFAULT_BLEND_WINDOW = "cosine"
DEFAULT_STITCHING = "crossfade"
"""The guiders' stitching unless told otherwise (the one place it is defined): cross-faded with a raised cosine, no
jump where a segment's own frames resume; ``"copy"`` is EDGE's and the paper's, and jolts at every seam."""


def check_stitching(stitching: str, blend_window: str = DEFAULT_BLEND_WINDOW) -> None:
    """Refuse an unknown stitching or blend window, naming the valid choices."""
    if stitching not in STITCHINGS:
        raise ValueError(f"`stitching` must be one of {STITCHINGS}, got {stitching!r}.")
    if blend_window not in BLEND_WINDOWS:
        raise ValueError(f"`blend_window` must be one of {BLEND_WINDOWS}, got {blend_window!r}.")


def fade_in(overlap: int, blend_window: str = DEFAULT_BLEND_WINDOW, **like) -> torch.Tensor:
    """The incoming segment's weight over an overlap of ``o`` frames, ``f((i + 1) / (o + 1))`` for i = 0..o-1.

    ``"linear"``: ``f(u) = u``; ``"cosine"``: ``f(u) = (1 - cos(pi u)) / 2``. Both are symmetric,
    ``f(u) + f(1 - u) = 1``, so the outgoing segment's weight is ``fade_in`` reversed.
    """
    check_stitching("crossfade", blend_window)
    u = torch.arange(1, overlap + 1, **like) / (overlap + 1)
    return u if blend_window == "linear" else (1 - torch.cos(math.pi * u)) / 2


def segment_windows(num_segments: int, segment_length: int, overlap: int, stitching: str,
                    blend_window: str = DEFAULT_BLEND_WINDOW, **like) -> torch.Tensor:
    """The overlap-add weight of every segment's frames, (K, L) (see the module docstring)."""
    check_stitching(stitching, blend_window)
    K, L, o = num_segments, segment_length, overlap
    windows = torch.ones(K, L, **like)
    if o == 0 or stitching == "average":
        return windows
    if stitching == "copy":
        windows[1:, :o] = 0
        return windows
    ramp = fade_in(o, blend_window, **like)
    windows[1:, :o] *= ramp
    windows[:-1, L - o :] *= ramp.flip(0)
    return windows


def overlap_add(x: torch.Tensor, overlap: int, stitching: str = "copy",
                blend_window: str = DEFAULT_BLEND_WINDOW) -> torch.Tensor:
    """The long sequence (B, L + (K-1)(L-o), *F) of segments (B, K, L, *F): each frame the windowed mean."""
    B, K, L = x.shape[:3]
    _check_overlap(overlap, L)
    hop = L - overlap
    if stitching == "copy" or overlap == 0:  # a gather: the first segment's frames, then each later one's own
        check_stitching(stitching, blend_window)
        return torch.cat([x[:, 0], x[:, 1:, overlap:].flatten(1, 2)], dim=1)
    windows = segment_windows(K, L, overlap, stitching, blend_window, dtype=x.dtype, device=x.device)
    frames = (torch.arange(K, device=x.device)[:, None] * hop + torch.arange(L, device=x.device)).flatten()
    total = L + (K - 1) * hop
    trailing = (1,) * (x.dim() - 3)
    weighted = (x * windows.reshape((1, K, L) + trailing)).flatten(1, 2)
    out = x.new_zeros((B, total) + x.shape[3:]).index_add_(1, frames, weighted)
    norm = x.new_zeros(total).index_add_(0, frames, windows.flatten())
    return out / norm.reshape((1, total) + trailing)


def split_segments(sequence: torch.Tensor, segment_length: int, overlap: int) -> torch.Tensor:
    """The inverse of `overlap_add` for agreeing segments: (B, T, *F) -> (B, K, L, *F) views copied out."""
    hop = segment_length - overlap
    return sequence.unfold(1, segment_length, hop).movedim(-1, 2).contiguous()


def stitch_overlaps(x: torch.Tensor, overlap: int, stitching: str = "copy",
                    blend_window: str = DEFAULT_BLEND_WINDOW) -> torch.Tensor:
    """Make consecutive segments (B, K, L, *F) agree on their ``overlap`` frames (`STITCHINGS`); a new tensor.

    ``"copy"`` is exact (each frame is one segment's value, bit for bit), for every overlap 0 <= o < L.
    """
    if overlap == 0:
        check_stitching(stitching, blend_window)
        return x
    return stitch_overlaps_(x.clone(), overlap, stitching, blend_window)


def stitch_overlaps_(x: torch.Tensor, overlap: int, stitching: str = "copy",
                     blend_window: str = DEFAULT_BLEND_WINDOW) -> torch.Tensor:
    """`stitch_overlaps` in place: x (B, K, L, *F) is overwritten on its overlaps and returned.

    With ``o <= L / 2`` every shared frame lies in exactly two segments, segment k's tail and k+1's head, so the
    overlap-add is a few operations on the (B, K-1, o, *F) overlaps (no loop over segments), with the values of
    `overlap_add` bit for bit; a wider overlap takes the general overlap-add.
    """
    check_stitching(stitching, blend_window)
    B, K, L = x.shape[:3]
    _check_overlap(overlap, L)
    o = int(overlap)
    if o == 0 or K < 2:
        return x
    if 2 * o > L:  # a frame in three or more segments
        return x.copy_(split_segments(overlap_add(x, o, stitching, blend_window), L, o))
    tails, heads = x[:, :-1, L - o :], x[:, 1:, :o]
    if stitching == "copy":  # heads and tails are disjoint frames of a segment: one copy, in any order
        heads.copy_(tails)
        return x
    if stitching == "average":  # overlap_add with unit windows: (tail + head) / 2
        mean = (tails + heads).div_(2)
    else:
        w_in, w_out, norm = _crossfade_weights(o, blend_window, x.dtype, x.device)
        shape = (o,) + (1,) * (x.dim() - 3)
        mean = (tails * w_out.reshape(shape)).add_(heads * w_in.reshape(shape)).div_(norm.reshape(shape))
    tails.copy_(mean)
    heads.copy_(mean)
    return x


@functools.lru_cache(maxsize=64)
def _crossfade_weights(overlap: int, blend_window: str, dtype: torch.dtype,
                       device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The incoming and outgoing segments' crossfade weights over an overlap and their sum (`segment_windows`'s)."""
    w_in = fade_in(overlap, blend_window, dtype=dtype, device=device)
    w_out = w_in.flip(0)
    return w_in, w_out, w_out + w_in


def _check_overlap(overlap: int, segment_length: int) -> None:
    if not 0 <= int(overlap) < int(segment_length):
        raise ValueError(f"`overlap` must satisfy 0 <= overlap < segment length {segment_length}, got {overlap}.")
