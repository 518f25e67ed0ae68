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
more model calls, are not done here). Every supported scheduler gives its next level, so every one works; a
multistep solver (DPM-Solver) keeps its own history of model outputs, which the replacement does not touch.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .conversions import NoiseLevel, _bcast

__all__ = ["KnownFrames", "impose_known"]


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
    """

    values: torch.Tensor
    mask: torch.Tensor

    def __post_init__(self) -> None:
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
                      start: int = 0) -> KnownFrames:
        """Known frames ``start .. start + T - 1`` of the long sequence, laid out on K overlapping segments.

        Args:
            values: (B or 1, T, *F) clean values of T consecutive frames of the long sequence.
            num_segments: K.
            segment_length: L.
            overlap: frames o shared by consecutive segments; segment k holds frames ``k (L - o) ..``.
            start: the long sequence's frame of ``values[:, 0]``.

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
        return cls(values=sequence[:, frames], mask=sequence_mask[frames])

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
