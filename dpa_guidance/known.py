"""Known frames: continuing a given motion by RePaint-style replacement (Lugmayr et al. 2022, "RePaint").

Some frames of some segments are known clean values ``x0_known``. After every scheduler step the known
frames of the state are replaced by the known values forward-noised to the step's next noise level,

    x_{t-1}[known] = alpha' x0_known + sigma' eps,      eps ~ N(0, I) from the sampler's generator,

with ``(alpha', sigma')`` the level the scheduler stepped to (``sqrt(abar')``, ``sqrt(1 - abar')`` for
diffusion; ``1 - s'``, ``s'`` for flow matching; :func:`dpa_guidance.conversions.scheduler_levels`). The
noise is stitched like the state (both copies of an overlap frame get the same draw), so overlaps stay
identical. After the last step the known frames are set to the known values exactly, so the result's
segments reproduce them bit for bit (in the state's dtype; the cross-faded ``sequence`` to rounding). The
unknown frames see noisy known neighbours at every step and are denoised to agree with them; this is an
approximation of conditioning on the known frames (RePaint's resampling jumps, which improve it at the cost of
more model calls, are not done here).

The final state on the known frames (the model's own clean estimate of them) generally differs from the known
values, and the unknown frames continue that estimate, so setting the known frames alone leaves a jump where a
known block meets generated frames. With ``KnownFrames.blend_frames = b > 0`` the end is a residual blend
(:func:`finish_known`): on the long sequence, the residual ``d = x0_known - x`` of the known frame next to an
unknown run is added to the run's first ``b`` frames with the raised-cosine weight

    w_i = (1 + cos(pi (i + 1) / (b + 1))) / 2,      i = 0 .. b - 1 frames away from the block,

(symmetrically before a known block that comes later in the sequence), so value and velocity at the junction
continue the known frames and the correction fades to zero; frames farther than ``b`` from every known block
are left as they are, the known frames are the known values exactly. Where the fades of two known blocks
meet (a gap shorter than ``2 b``) their weights are scaled to sum to at most 1. ``b = 0`` (default) is the plain
replacement above, bit for bit. Every supported scheduler gives its next level, so every one works; a
multistep solver (DPM-Solver) keeps its own history of model outputs, which the replacement does not touch.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass

import torch

from .conversions import NoiseLevel, _bcast
from .stitching import overlap_add, split_segments

__all__ = ["KnownFrames", "blend_weights", "finish_known", "impose_known"]


@dataclass(frozen=True)
class KnownFrames:
    """Clean values of the frames that are known: ``values`` (B or 1, K, L, *F) where ``mask`` (K, L) is True.

    Entries where the mask is False are ignored (they may hold anything, NaN included). Consecutive
    segments share ``overlap`` frames, so the mask and the known values must agree there: segment k's last
    ``o`` frames are segment k+1's first ``o`` (:meth:`from_sequence` builds such a layout from frames of
    the long sequence).

    Attributes:
        values: (B or 1, K, L, *F) clean x0 values (a leading 1 is shared by the whole batch).
        mask: (K, L) bool, True on the known frames.
        blend_frames: b >= 0; after the last step the residual between the known values and the final state on
            them fades into the ``b`` unknown frames next to every known block (:func:`finish_known`, the module
            docstring). 0 (default): the known frames are only set, nothing else changes.
    """

    values: torch.Tensor
    mask: torch.Tensor
    blend_frames: int = 0

    def __post_init__(self) -> None:
        try:
            blend = operator.index(self.blend_frames)
        except TypeError:
            blend = None
        if blend is None or isinstance(self.blend_frames, bool) or blend < 0:
            raise ValueError(f"`blend_frames` must be an integer >= 0 (0: no blend), got {self.blend_frames!r}.")
        object.__setattr__(self, "blend_frames", int(blend))
        if not isinstance(self.mask, torch.Tensor) or self.mask.dtype != torch.bool or self.mask.dim() != 2:
            got = tuple(self.mask.shape) if isinstance(self.mask, torch.Tensor) else type(self.mask).__name__
            raise ValueError(f"`known.mask` must be a (segments, frames) bool tensor, got {got}.")
        if not isinstance(self.values, torch.Tensor) or self.values.dim() < 3 or \
                tuple(self.values.shape[1:3]) != tuple(self.mask.shape):
            got = tuple(self.values.shape) if isinstance(self.values, torch.Tensor) else type(self.values).__name__
            raise ValueError(f"`known.values` must be (batch or 1, {self.mask.shape[0]} segments, "
                             f"{self.mask.shape[1]} frames, *features) like `known.mask`, got {got}.")
        if not torch.isfinite(self.values[:, self.mask.to(self.values.device)]).all():
            raise ValueError("`known.values` contains NaN or inf on known frames.")

    @classmethod
    def from_sequence(cls, values: torch.Tensor, num_segments: int, segment_length: int, overlap: int,
                      start: int = 0, blend_frames: int = 0) -> KnownFrames:
        """Known frames ``start .. start + T - 1`` of the long sequence, laid out on K overlapping segments.

        Args:
            values: (B or 1, T, *F) clean values of T consecutive frames of the long sequence.
            num_segments: K.
            segment_length: L.
            overlap: frames o shared by consecutive segments; segment k holds frames ``k (L - o) ..``.
            start: the long sequence's frame of ``values[:, 0]``.
            blend_frames: the residual blend's length b (the class's attribute; 0: none).

        Returns:
            The known frames, consistent on every overlap.
        """
        K, L, o = int(num_segments), int(segment_length), int(overlap)
        if not 0 <= o < L:
            raise ValueError(f"`overlap` must satisfy 0 <= overlap < segment_length={L}, got {overlap}.")
        if not isinstance(values, torch.Tensor) or values.dim() < 2:
            got = tuple(values.shape) if isinstance(values, torch.Tensor) else type(values).__name__
            raise ValueError(f"`values` must be (batch or 1, frames, *features), got {got}.")
        total, T = L + (K - 1) * (L - o), values.shape[1]
        if K < 1 or T < 1 or not 0 <= int(start) <= total - T:
            raise ValueError(f"known frames {start}..{int(start) + T - 1} must lie in the long sequence's {total} "
                             f"frames (K={K} segments of {L}, overlap {o}), with at least one frame.")
        sequence_mask = torch.zeros(total, dtype=torch.bool)
        sequence_mask[int(start):int(start) + T] = True
        sequence = values.new_zeros((values.shape[0], total) + values.shape[2:])
        sequence[:, int(start):int(start) + T] = values
        hop = L - o
        frames = torch.arange(K)[:, None] * hop + torch.arange(L)[None, :]  # (K, L) frame of the long sequence
        return cls(values=sequence[:, frames], mask=sequence_mask[frames], blend_frames=blend_frames)

    def check(self, shape: tuple[int, ...], overlap: int) -> None:
        """Refuse known frames that do not fit a state of ``shape`` (B, K, L, *F) or disagree on the overlaps."""
        B, K, L = shape[:3]
        if self.values.shape[0] not in (1, B) or tuple(self.values.shape[1:]) != tuple(shape[1:]):
            raise ValueError(f"`known.values` must be (1 or {B}, {', '.join(map(str, shape[1:]))}) like the state, "
                             f"got {tuple(self.values.shape)}.")
        o = int(overlap)
        for k in range(K - 1 if o else 0):
            tail, head = self.mask[k, L - o:], self.mask[k + 1, :o]
            both = tail & head
            same = torch.equal(self.values[:, k, L - o:][:, both], self.values[:, k + 1, :o][:, both])
            if not (torch.equal(tail, head) and same):
                raise ValueError(f"known frames disagree on the overlap of segments {k} and {k + 1}: segment "
                                 f"{k}'s last {o} frames are segment {k + 1}'s first, so their mask and values must "
                                 "be equal there (build them with `KnownFrames.from_sequence`).")


def impose_known(x: torch.Tensor, known: KnownFrames, level: NoiseLevel | None,
                 noise: torch.Tensor | None = None) -> torch.Tensor:
    """The state x (B, K, L, *F) with its known frames set to ``alpha x0_known + sigma noise`` (None: x0_known)."""
    values = known.values.to(device=x.device, dtype=x.dtype)
    if level is not None:
        values = _bcast(level.alpha, values) * values + _bcast(level.sigma, noise) * noise
    mask = known.mask.to(x.device).reshape(known.mask.shape + (1,) * (x.dim() - 3))
    return torch.where(mask, values, x)


def blend_weights(blend_frames: int, **like) -> torch.Tensor:
    """The residual blend's weights ``(1 + cos(pi (i + 1) / (b + 1))) / 2`` for i = 0..b-1, falling from ~1 to ~0.

    ``like`` are tensor options (``dtype``, ``device``).
    """
    b = int(blend_frames)
    if b < 0:
        raise ValueError(f"`blend_frames` must be >= 0, got {blend_frames}.")
    u = torch.arange(1, b + 1, **like) / (b + 1)
    return (1 + torch.cos(math.pi * u)) / 2


def finish_known(x: torch.Tensor, known: KnownFrames, overlap: int) -> torch.Tensor:
    """The final state x (B, K, L, *F) with its known frames set to the known values, the residual blended.

    With ``known.blend_frames = 0`` this is ``impose_known(x, known, None)``. Otherwise, on the long sequence
    (segments joined by copy, as the sampler stitches the state), every unknown frame within ``b`` frames after
    a known block gets the residual ``x0_known - x`` of the block's last frame times :func:`blend_weights`, and
    within ``b`` frames before a known block the residual of its first frame (mirrored weights); both fades
    meeting in a short gap are scaled to sum to at most 1. The known frames are the known values exactly, the
    other frames are unchanged; the result's segments agree on their ``overlap`` frames.
    """
    if known.blend_frames == 0:
        return impose_known(x, known, None)
    L, o = x.shape[2], int(overlap)
    values = known.values.to(device=x.device, dtype=x.dtype)
    mask = overlap_add(known.mask.to(x.device)[None], o, "copy")[0]  # (T,) bool
    sequence = overlap_add(x, o, "copy")  # (B, T, *F)
    targets = overlap_add(values, o, "copy")  # (B or 1, T, *F)
    T = mask.shape[0]
    trailing = (1,) * (x.dim() - 3)
    residual = torch.where(mask.reshape((1, T) + trailing), targets - sequence, torch.zeros_like(sequence))
    frames = torch.arange(T, device=x.device)
    before = torch.where(mask, frames, torch.full_like(frames, -1)).cummax(0).values  # last known frame <= t
    after = torch.where(mask, frames, torch.full_like(frames, T)).flip(0).cummin(0).values.flip(0)  # first >= t
    b = known.blend_frames
    ramp = torch.cat([blend_weights(b, dtype=x.dtype, device=x.device), x.new_zeros(1)])  # index b: weight 0
    w_before = torch.where(before >= 0, ramp[(frames - before - 1).clamp(0, b)], x.new_zeros(()))
    w_after = torch.where(after < T, ramp[(after - frames - 1).clamp(0, b)], x.new_zeros(()))
    w_before, w_after = w_before.masked_fill(mask, 0), w_after.masked_fill(mask, 0)
    scale = (w_before + w_after).clamp_min(1)
    w_before, w_after = ((w / scale).reshape((1, T) + trailing) for w in (w_before, w_after))
    correction = w_before * residual[:, before.clamp(0, T - 1)] + w_after * residual[:, after.clamp(0, T - 1)]
    touched = (w_before > 0) | (w_after > 0)
    blended = torch.where(touched, sequence + correction, sequence)
    blended = torch.where(mask.reshape((1, T) + trailing), targets, blended)
    return split_segments(blended, L, o)
