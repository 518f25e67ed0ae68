"""One denoising step's mixing problem: control energy plus boundary costs, a convex quadratic in w.

Notation (docs/method.md; paper Eqs. 3-9). Per segment k of a batch element, with guidance
scale ``s`` and the model's native predictions ``U`` (unconditional), ``A`` (source), ``B`` (target):

    P_k(w) = U + s * ((1 - w_k) (A - U) + w_k (B - U))           mixed prediction   (Eq. 3)
    u_k(w) = eps(P_k(w)) - eps(U)                                 control            (Eq. 4)
    E(w)   = sum_k mean(u_k^2)                                    raw control energy (Eq. 8)
    C(w)   = sum_k mean((R(x0(P_k))[L-o:] - R(x0(P_k+1))[:o])^2)  overlap cost       (Eq. 9)
    V(w)   = sum_k mean((D x0(P_k)[L-o:] - D x0(P_k+1)[:o])^2)    junction cost (D: frame difference)
    J(w)   = energy_weight * c_t * E(w) + lam * C(w) + junction_weight * V(w) + pins + prior

``R`` subtracts each overlap window's first-frame value on the root-translation channels. ``V`` asks the two
segments to move alike across their shared frames (velocity; with ``junction_order=2`` also acceleration): under
any stitching the velocity of the stitched sequence at an overlap's boundaries is then continuous. Every term
is a square of an affine function of w, so ``J(w) = w^T Q w + 2 q^T w + c`` with a tridiagonal Q
(:meth:`MixingProblem.quadratic`), which :func:`dpa_guidance.solvers.solve_exact` minimises exactly.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence

import numpy as np
import torch

from .conversions import NoiseLevel, _bcast, check_prediction_type, eps_scale, x0_state_coefficients
from .stitching import (
    DEFAULT_BLEND_WINDOW,
    DEFAULT_STITCHING,
    STITCHINGS,
    check_stitching,
    stitch_overlaps,
    stitch_overlaps_,
)

__all__ = ["DEFAULT_PINS", "ENERGY_WEIGHTINGS", "JUNCTION_ORDERS", "ROOT_ALIGNMENTS", "STITCHINGS", "MixingProblem",
           "check_stitching", "normalize_pins", "ramp_weights", "step_energy_scale", "stitch_overlaps"]

ROOT_ALIGNMENTS = ("cost", "shift")
JUNCTION_ORDERS = (1, 2)
ENERGY_WEIGHTINGS = ("none", "ddim", "kl")
DEFAULT_PINS = {0: 0.0, -1: 1.0}


def step_energy_scale(
    weighting: str, level: NoiseLevel, level_next: NoiseLevel, noise_std: torch.Tensor | float = 0.0
) -> torch.Tensor:
    """The energy weight ``c_t`` of one step for ``energy_weighting`` in ``ENERGY_WEIGHTINGS``.

    ``"ddim"`` squares the coefficient that turns an eps-space control into a shift of the DDIM mean,
    ``sqrt(sigma'^2 - std^2) - alpha' sigma / alpha``; ``"kl"`` divides it by ``2 std^2`` (the Gaussian
    KL between controlled and uncontrolled steps), falling back to ``"ddim"`` where ``std = 0``.
    """
    if weighting not in ENERGY_WEIGHTINGS:
        raise ValueError(f"`energy_weighting` must be one of {ENERGY_WEIGHTINGS}, got {weighting!r}.")
    if weighting == "none":
        return torch.ones_like(level.alpha)
    std = torch.as_tensor(noise_std, dtype=level.alpha.dtype)
    signal = level.alpha.clamp_min(torch.finfo(level.alpha.dtype).tiny)
    mean_coef = (level_next.sigma**2 - std**2).clamp_min(0).sqrt() - level_next.alpha * level.sigma / signal
    scale = mean_coef**2
    if weighting == "kl":
        scale = torch.where(std > 0, scale / (2 * std.clamp_min(1e-30) ** 2), scale)
    # At alpha = 0 (flow matching's first step) the eps-space control is identically 0: weight it 0, not inf.
    return torch.where(level.alpha > 0, scale, torch.zeros_like(scale))


def ramp_weights(num_segments: int, batch_size: int = 1, **like) -> torch.Tensor:
    """Linear ramp 0..1 over the segments, (batch_size, num_segments)."""
    return torch.linspace(0.0, 1.0, num_segments, **like).expand(batch_size, num_segments).clone()


def normalize_pins(pins: Mapping[int, float] | None, num_segments: int) -> dict[int, float]:
    """Pins with non-negative segment indices; refuses out-of-range indices and non-finite values."""
    out: dict[int, float] = {}
    for index, value in (pins or {}).items():
        k = int(index) + (num_segments if int(index) < 0 else 0)
        if not 0 <= k < num_segments:
            raise ValueError(f"pin index {index} is out of range for {num_segments} segments.")
        if not math.isfinite(float(value)):
            raise ValueError(f"pin value for segment {index} must be finite, got {value}.")
        out[k] = float(value)
    return out


class MixingProblem:
    """The per-step objective J(w) for a batch of segmented sequences, tensors (B, K, L, *F).

    Args:
        x_t: current state, (B, K, L, *F).
        uncond, source, target: the model's native predictions U, A, B, shaped like ``x_t``.
        alpha_bar: cumulative signal level of the step, a float or (B,) (diffusion models).
        prediction_type: one of ``"epsilon"``, ``"sample"``, ``"v_prediction"``, ``"flow"``.
        guidance_scale: CFG weight ``s`` of this step (``s = 1``: the convex mix of A and B).
        overlap: frames ``o`` shared by consecutive segments, ``0 <= o < L``.
        lam: weight of the overlap cost C.
        energy_weight, energy_scale: the energy enters J as ``energy_weight * energy_scale * E``;
            ``energy_scale`` is the step's ``c_t`` (float or (B,)).
        pins: ``{segment: weight}``; defaults to the source first (0) and the target last (1).
        root_channels: indices on the first feature axis holding root translation.
        root_alignment: ``"cost"`` compares overlap windows relative to their first frame;
            ``"shift"`` also moves segment k+1's root to continue segment k's (see :meth:`stitch`).
        stitching: how :meth:`stitch` makes the overlaps agree: ``"crossfade"`` (default,
            `dpa_guidance.stitching.DEFAULT_STITCHING`), ``"average"`` or ``"copy"`` (EDGE's)
            (`dpa_guidance.stitching.STITCHINGS`), for every overlap ``0 <= o < L``.
        blend_window: the crossfade's ramp, ``"cosine"`` (default) or ``"linear"`` (`BLEND_WINDOWS`).
        junction_weight: weight of the junction cost V in J (0: none); needs ``o > junction_order``.
        junction_order: 1 (velocity) or 2 (velocity and acceleration) in V.
        pin_weight: ``None`` for hard pins, else the weight of ``sum (w_k - pin_k)^2`` in J.
        prior_weight, w_ref: adds ``prior_weight * sum_k (w_k - w_ref_k)^2``; ``w_ref`` (K,) or
            (B, K), default the linear ramp.
        sigma: flow-matching noise level (``prediction_type="flow"``) instead of ``alpha_bar``.
        linear: (B, K) or (K,) coefficients ``l`` of a linear term ``sum_k l_k w_k`` in J, e.g. a critic's
            first-order term (:func:`dpa_guidance.critic.critic_linear_term`); J stays a convex quadratic.
        check_finite: refuse predictions holding NaN or inf (a pass over each, and a host sync on an
            accelerator); :class:`~dpa_guidance.sampling.LongRangeSampler`, which checks its model's output,
            passes False.
    """

    def __init__(
        self,
        x_t: torch.Tensor,
        uncond: torch.Tensor,
        source: torch.Tensor,
        target: torch.Tensor,
        alpha_bar: torch.Tensor | float | None = None,
        prediction_type: str = "sample",
        guidance_scale: float = 2.0,
        overlap: int = 0,
        lam: float = 1.0,
        energy_weight: float = 1.0,
        energy_scale: torch.Tensor | float = 1.0,
        pins: Mapping[int, float] | None = DEFAULT_PINS,
        root_channels: Sequence[int] = (),
        root_alignment: str = "cost",
        pin_weight: float | None = None,
        prior_weight: float = 0.0,
        w_ref: torch.Tensor | None = None,
        sigma: torch.Tensor | float | None = None,
        stitching: str = DEFAULT_STITCHING,
        blend_window: str = DEFAULT_BLEND_WINDOW,
        junction_weight: float = 0.0,
        junction_order: int = 1,
        linear: torch.Tensor | None = None,
        check_finite: bool = True,
    ) -> None:
        self.prediction_type = check_prediction_type(prediction_type)
        _check_states(x_t, uncond, source, target, check_finite)
        self.batch_size, self.num_segments, self.segment_length = x_t.shape[:3]
        B, K, L = x_t.shape[:3]
        if not 0 <= int(overlap) < L:
            raise ValueError(f"`overlap` must satisfy 0 <= overlap < segment length {L}, got {overlap}.")
        if root_alignment not in ROOT_ALIGNMENTS:
            raise ValueError(f"`root_alignment` must be one of {ROOT_ALIGNMENTS}, got {root_alignment!r}.")
        check_stitching(stitching, blend_window)
        for name, value in (("lam", lam), ("energy_weight", energy_weight), ("prior_weight", prior_weight),
                            ("junction_weight", junction_weight)):
            if not (math.isfinite(float(value)) and float(value) >= 0):
                raise ValueError(f"`{name}` must be a finite number >= 0, got {value}.")
        if pin_weight is not None and not (math.isfinite(float(pin_weight)) and float(pin_weight) >= 0):
            raise ValueError(f"`pin_weight` must be None (hard pins) or a finite number >= 0, got {pin_weight}.")
        self.overlap = int(overlap)
        self.guidance_scale = float(guidance_scale)
        self.lam, self.energy_weight, self.prior_weight = float(lam), float(energy_weight), float(prior_weight)
        self.pin_weight = None if pin_weight is None else float(pin_weight)
        self.pins = normalize_pins(pins, K)
        self.root_alignment = root_alignment
        self.stitching, self.blend_window = stitching, blend_window
        self.junction_weight, self.junction_order = float(junction_weight), _check_junction(
            junction_order, junction_weight, overlap)
        self.root_channels = _check_root_channels(root_channels, x_t)
        self.level = _noise_level(prediction_type, alpha_bar, sigma, B)
        self.energy_scale = _per_batch(energy_scale, B, "energy_scale")
        self.w_ref = self._reference(w_ref)
        self.linear = None if linear is None else _check_linear(linear, B, K)

        self.x_t, self.uncond = x_t, uncond
        # P_k(w) = P0 + w_k * dP with P0 = U + s (A - U) and dP = s (B - A): everything below follows from them.
        # B - A and A - U are written side by side, (B, K, 2, L, *F), so that the energy's inner products are
        # one batched matrix product of that buffer as it lies (`_energy_gram`); s is applied to the small ones.
        dtype = torch.promote_types(torch.promote_types(uncond.dtype, source.dtype), target.dtype)
        pair = torch.empty((B, K, 2) + tuple(x_t.shape[2:]), dtype=dtype, device=uncond.device)
        torch.sub(target, source, out=pair[:, :, 0])
        torch.sub(source, uncond, out=pair[:, :, 1])
        self._pair = pair
        self.p0 = torch.add(uncond, pair[:, :, 1], alpha=self.guidance_scale)
        self._eps_scale = eps_scale(prediction_type, self.level)  # u = eps_scale * (P - U): eps offsets cancel
        self._x0_scale, self._x0_state = x0_state_coefficients(prediction_type, self.level)

    def add_linear(self, linear: torch.Tensor) -> None:
        """Add ``sum_k l_k w_k`` to J (``linear`` (B, K) or (K,)), before the solver first reads the system."""
        if "_host_system" in self.__dict__:
            raise RuntimeError("the linear term must be added before the problem's system is built.")
        linear = _check_linear(linear, self.batch_size, self.num_segments)
        self.linear = linear if self.linear is None else self.linear + linear

    @functools.cached_property
    def dp(self) -> torch.Tensor:
        """``dP = s (B - A)``, (B, K, L, *F): P(w) = P0 + w dP."""
        return self.guidance_scale * self._pair[:, :, 0]

    # ----------------------------------------------------------------------------- direct evaluation
    def mixed(self, w: torch.Tensor) -> torch.Tensor:
        """The mixed native prediction P(w), (B, K, L, *F): one pass, ``P0 + (s w) (B - A)``."""
        return torch.addcmul(self.p0, _seg(self.guidance_scale * w, self.p0), self._pair[:, :, 0])

    def control(self, w: torch.Tensor) -> torch.Tensor:
        """The eps-space control ``u(w) = eps(P(w)) - eps(U)``, (B, K, L, *F)."""
        return _bcast(self._eps_scale, self.p0) * (self.mixed(w) - self.uncond)

    def x0(self, w: torch.Tensor) -> torch.Tensor:
        """Tweedie x0 estimate of the mixed prediction, (B, K, L, *F)."""
        return self._to_x0(self.mixed(w))

    @property
    def _x0_offset(self) -> torch.Tensor:
        """The x0 estimate's offset ``state * x_t`` (:func:`~dpa_guidance.conversions.x0_coefficients`)."""
        if self._x0_state is None:
            return torch.zeros_like(self.x_t)
        return _factor(self._x0_state, self.x_t) * self.x_t

    def _to_x0(self, prediction: torch.Tensor, frames: tuple[slice, slice] | None = None) -> torch.Tensor:
        """``scale * prediction + state * x_t``; ``frames`` (segments, frames) when ``prediction`` is that part."""
        x0 = prediction if _is_one(self._x0_scale) else _factor(self._x0_scale, prediction) * prediction
        if self._x0_state is not None:
            x_t = self.x_t if frames is None else self.x_t[(slice(None),) + frames]
            x0 = x0 + _factor(self._x0_state, x_t) * x_t
        return x0

    def energy(self, w: torch.Tensor) -> torch.Tensor:
        """Raw control energy ``sum_k mean(u_k^2)`` (c_t = 1), (B,)."""
        return self.control(w).pow(2).flatten(2).mean(-1).sum(-1)

    def overlap_cost(self, w: torch.Tensor) -> torch.Tensor:
        """Overlap cost C(w) between the root-aligned x0 windows of consecutive segments, (B,)."""
        if self.overlap == 0 or self.num_segments < 2:
            return self.x_t.new_zeros(self.batch_size)
        tails, heads = self._windows(self.x0(w))
        return (tails - heads).pow(2).flatten(2).mean(-1).sum(-1)

    def junction_cost(self, w: torch.Tensor) -> torch.Tensor:
        """Junction cost V(w): how differently consecutive segments move across their shared frames, (B,)."""
        if not self._has_junction:
            return self.x_t.new_zeros(self.batch_size)
        tails, heads = self._junction_windows(self.x0(w))
        return (tails - heads).pow(2).flatten(2).mean(-1).sum(-1)

    def objective(self, w: torch.Tensor) -> torch.Tensor:
        """J(w) with the step's energy scale, soft pins and prior, (B,)."""
        w = self._check_w(w)
        scale = self.energy_scale.to(w.dtype).to(self.p0.dtype)  # (B,): c_t in the predictions' dtype
        scale = float(scale[0]) if _is_uniform(scale) else _to_device(scale, w.device)
        total = self.energy_weight * scale * self.energy(w) + self.lam * self.overlap_cost(w)
        if self._has_junction:
            total = total + self.junction_weight * self.junction_cost(w)
        if self.pin_weight is not None and self.pins:
            idx, val = self._pin_tensors(w)
            total = total + self.pin_weight * (w[:, idx] - val).pow(2).sum(-1)
        if self.prior_weight > 0:
            total = total + self.prior_weight * (w - self.w_ref.to(w)).pow(2).sum(-1)
        if self.linear is not None:
            total = total + (w * _to_device(self.linear, w.device).to(w.dtype)).sum(-1)
        return total

    # ------------------------------------------------------------------------------ quadratic form
    @functools.cached_property
    def _energy_gram(self) -> torch.Tensor:
        """Energy Gram (B, K, 2, 2), float64, of ``[dP, P0 - U]``: ``mean(u_k^2) = [w_k, 1] G [w_k, 1]^T``.

        One batched matrix product of the ``[B - A, A - U]`` buffer in the input dtype; the scale ``s`` and the
        eps coefficient are applied in float64.
        """
        B, K = self.batch_size, self.num_segments
        vecs = self._pair.reshape(B * K, 2, -1)  # a view
        raw = torch.bmm(vecs, vecs.transpose(1, 2)).reshape(B, K, 2, 2).to(torch.float64)
        return raw * _factor(self.guidance_scale**2 * self._eps_scale**2 / vecs.shape[-1], raw)

    @functools.cached_property
    def _grams(self) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """Raw inner products in float64: energy (B, K, 2, 2), overlap and junction Grams (B, K-1, 3, 3).

        Energy: `_energy_gram`. Overlap: of ``[b_k, -e_k+1, r_k] / m`` with ``R(x0_k)[L-o:] - R(x0_k+1)[:o] =
        w_k b_k - w_k+1 e_k+1 + r_k`` (None without overlap); junction: the same with the frame differences of
        the windows (None without a junction term).

        Batched matrix products in the input dtype, on the predictions' device; only the small systems are
        float64. The overlap's vectors are formed on the overlap frames only (x0 is affine in the prediction
        and the state), and R, being linear, is applied to their combinations.
        """
        B, K, L, o = self.batch_size, self.num_segments, self.segment_length, self.overlap
        energy = self._energy_gram
        if o == 0 or K < 2:
            return energy, None, None
        tails, heads = (slice(None, -1), slice(L - o, None)), (slice(1, None), slice(None, o))
        windows = self._pair.new_empty((B, K - 1, 3, o) + tuple(self.x_t.shape[3:]))
        scale = self._x0_scale
        diff = self._pair[:, :, 0]  # B - A; dx = x0_scale * s * (B - A), the factors applied to the Gram
        windows[:, :, 0].copy_(diff[:, :-1, L - o :])
        torch.neg(diff[:, 1:, :o], out=windows[:, :, 1])
        torch.sub(self._to_x0(self.p0[:, :-1, L - o :], tails), self._to_x0(self.p0[:, 1:, :o], heads),
                  out=windows[:, :, 2])
        _align_roots_(windows, self.root_channels, frame_dim=3)
        rows = windows.reshape(B * (K - 1), 3, -1)
        overlap = torch.bmm(rows, rows.transpose(1, 2)).reshape(B, K - 1, 3, 3).to(torch.float64)
        f = self.guidance_scale * scale  # dx = x0_scale * s * (B - A): the Gram's first two rows and columns
        if _is_uniform(f):
            f = float(f.reshape(-1)[0])
            factors = torch.tensor([[f * f, f * f, f], [f * f, f * f, f], [f, f, 1.0]], dtype=torch.float64)
        else:
            v = torch.stack([f, f, torch.ones_like(f)], dim=-1)  # (B, 3)
            factors = (v[:, :, None] * v[:, None, :])[:, None]  # (B, 1, 3, 3)
        overlap = overlap * _to_device(factors / rows.shape[-1], overlap.device)
        junction = None
        if self._has_junction:
            dx = _factor(scale, self.dp) * self.dp
            junction = _pair_gram(self._junction_windows(dx), self._junction_windows(self._to_x0(self.p0)))
        return energy, overlap, junction

    @functools.cached_property
    def _host_system(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The tridiagonal ``(diag, off, q, c)`` of :meth:`quadratic` on the host, from one copy of the Grams.

        On an accelerator this copy is the step's one host synchronisation: the solvers work on the host.
        """
        grams = self._grams
        if grams[0].device.type != "cpu":  # one device-to-host copy of all the Grams together: the sync
            present = [g for g in grams if g is not None]
            packed = torch.cat([g.reshape(self.batch_size, -1) for g in present], dim=1).cpu()
            parts = iter(packed.split([g[0].numel() for g in present], dim=1))
            grams = tuple(None if g is None else next(parts).reshape(g.shape) for g in grams)
        return self._tridiagonal(*(None if g is None else g.numpy() for g in grams))

    def _tridiagonal(self, energy, overlap, junction) -> tuple:
        """``(diag (B, K), off (B, K-1), q (B, K), c (B,))`` of J from the Grams, float64 tensors on their device.

        Given NumPy arrays (the host's copy, `_host_system`), NumPy arrays: the small system's few dozen
        operations cost microseconds there.
        """
        B, K = self.batch_size, self.num_segments
        host = isinstance(energy, np.ndarray)
        if host:
            scale, ref, off = self.energy_scale.numpy(), self.w_ref.numpy(), np.zeros((B, K - 1))
        else:
            f64 = dict(dtype=torch.float64, device=energy.device)
            scale, ref, off = self.energy_scale.to(**f64), self.w_ref.to(**f64), torch.zeros(B, K - 1, **f64)
        scale = (self.energy_weight * scale)[:, None]
        diag = scale * energy[..., 0, 0]
        q = scale * energy[..., 0, 1]
        c = (scale * energy[..., 1, 1]).sum(-1)
        pairs = [(weight, gram) for weight, gram in ((self.lam, overlap), (self.junction_weight, junction))
                 if gram is not None and weight > 0]
        if pairs:
            g = sum(weight * gram for weight, gram in pairs)
            diag[:, :-1] += g[..., 0, 0]
            diag[:, 1:] += g[..., 1, 1]
            off = off + g[..., 0, 1]
            q[:, :-1] += g[..., 0, 2]
            q[:, 1:] += g[..., 1, 2]
            c = c + g[..., 2, 2].sum(-1)
        if self.pin_weight is not None:
            for k, v in self.pins.items():
                diag[:, k] += self.pin_weight
                q[:, k] -= self.pin_weight * v
                c = c + self.pin_weight * v * v
        if self.prior_weight > 0:
            ref = ref + 0 * q  # (K,) or (B, K) as (B, K)
            diag = diag + self.prior_weight
            q = q - self.prior_weight * ref
            c = c + self.prior_weight * (ref**2).sum(-1)
        if self.linear is not None:
            q = q + 0.5 * (self.linear.numpy() if host else _to_device(self.linear, q.device))
        return diag, off, q, c

    def quadratic(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(Q, q, c)`` in float64 with ``J(w) = w^T Q w + 2 q^T w + c``; Q (B, K, K) is tridiagonal."""
        diag, off, q, c = self._tridiagonal(*self._grams)
        Q = torch.diag_embed(diag) + torch.diag_embed(off, 1) + torch.diag_embed(off, -1)
        return Q, q, c

    def evaluate(self, w: torch.Tensor, mixed: torch.Tensor | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(energy, overlap_cost, objective)`` at w, each (B,) float64, on the predictions' device.

        Equal to :meth:`energy`, :meth:`overlap_cost` and :meth:`objective` (what the sampler records at every
        step), from what the step already has: the energy from its inner products (one batched matrix product),
        the boundary costs from the solver's when it built them, else from the overlaps of ``mixed``, the mixed
        prediction P(w) (given, or formed here).
        """
        w = self._check_w(w).to(dtype=torch.float64, device=self.p0.device)
        gram = self._energy_gram  # [w, 1] G [w, 1]^T per segment, summed
        energy = (w * (w * gram[..., 0, 0] + 2 * gram[..., 0, 1]) + gram[..., 1, 1]).sum(-1)
        junction = None
        if "_grams" in self.__dict__:
            _, overlap_gram, junction_gram = self._grams
            overlap = torch.zeros_like(energy)
            if overlap_gram is not None:
                v3 = torch.stack([w[:, :-1], w[:, 1:], torch.ones_like(w[:, 1:])], dim=-1)[..., None]  # (B, K-1, 3, 1)
                overlap = (v3.mT @ overlap_gram @ v3).sum((1, 2, 3))
                if junction_gram is not None:
                    junction = (v3.mT @ junction_gram @ v3).sum((1, 2, 3))
        else:
            overlap, junction = self._boundary_costs(self.mixed(w) if mixed is None else mixed)
        total = _factor(self.energy_weight * self.energy_scale, energy) * energy + self.lam * overlap
        if junction is not None and self.junction_weight > 0:
            total = total + self.junction_weight * junction
        if self.pin_weight is not None and self.pins:
            idx, val = self._pin_tensors(w)
            total = total + self.pin_weight * (w[:, idx] - val).pow(2).sum(-1)
        if self.prior_weight > 0:
            total = total + self.prior_weight * (w - _to_device(self.w_ref, w.device)).pow(2).sum(-1)
        if self.linear is not None:
            total = total + (w * _to_device(self.linear, w.device)).sum(-1)
        return energy, overlap, total

    def _boundary_costs(self, mixed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Overlap and junction cost (each (B,) float64; junction None without one) of P(w) = ``mixed``.

        A pass over the overlap frames only.
        """
        B, K, L, o = self.batch_size, self.num_segments, self.segment_length, self.overlap
        if o == 0 or K < 2:
            return torch.zeros(B, dtype=torch.float64, device=mixed.device), None
        tails, heads = (slice(None, -1), slice(L - o, None)), (slice(1, None), slice(None, o))
        diff = self._to_x0(mixed[:, :-1, L - o :], tails) - self._to_x0(mixed[:, 1:, :o], heads)
        _align_roots_(diff, self.root_channels, frame_dim=2)
        rows = diff.reshape(B * (K - 1), 1, -1)
        overlap = (torch.bmm(rows, rows.transpose(1, 2)).reshape(B, K - 1).to(torch.float64)
                   / rows.shape[-1]).sum(-1)
        junction = None
        if self._has_junction:
            x0_tails, x0_heads = self._junction_windows(self._to_x0(mixed))
            junction = (x0_tails - x0_heads).pow(2).flatten(2).mean(-1).sum(-1).to(torch.float64)
        return overlap, junction

    # ------------------------------------------------------------------------------------ stitching
    def stitch(self, prediction: torch.Tensor) -> torch.Tensor:
        """Stitch a native prediction with the problem's stitching (after the root shift if chosen).

        ``"copy"``: ``P_k+1[:o] <- P_k[L-o:]``; ``"average"`` and ``"crossfade"``: the windowed mean of the
        segments holding each frame, written to all of them (`dpa_guidance.stitching`). The map is affine in
        the predictions, so the objective stays quadratic whatever the stitching. Returns a new tensor.

        With ``root_alignment="shift"`` the root channels of segment k+1's x0 are first offset by
        ``x0_k[L-o] - x0_k+1[0]`` (accumulated along the sequence), then converted back to the
        native prediction.
        """
        return self.stitch_(prediction.clone())

    def stitch_(self, prediction: torch.Tensor) -> torch.Tensor:
        """:meth:`stitch` in place where it can (the root shift makes a new tensor); returns the result."""
        if self.root_alignment == "shift" and self.root_channels and self.overlap > 0:
            prediction = self._shift_roots(prediction)
        return stitch_overlaps_(prediction, self.overlap, self.stitching, self.blend_window)

    def _shift_roots(self, prediction: torch.Tensor) -> torch.Tensor:
        """The root shift of :meth:`stitch`: a cumulative sum of the junctions' root offsets, no loop over segments."""
        x0 = _bcast(self._x0_scale, prediction) * prediction + self._x0_offset
        L, o, rc = self.segment_length, self.overlap, list(self.root_channels)
        delta = x0[:, :-1, L - o][:, :, rc] - x0[:, 1:, 0][:, :, rc]  # (B, K-1, R, ...): each junction's offset
        shift = torch.cat([torch.zeros_like(delta[:, :1]), delta], dim=1).cumsum(1)  # segment k: the first k's sum
        x0[:, :, :, rc] += shift[:, :, None]
        return (x0 - self._x0_offset) / _bcast(self._x0_scale, x0)

    # ------------------------------------------------------------------------------------- helpers
    def _windows(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Root-aligned tails ``R(x_k[L-o:])`` and heads ``R(x_k+1[:o])``, each (B, K-1, o, *F)."""
        L, o = self.segment_length, self.overlap
        tails, heads = x[:, :-1, L - o :], x[:, 1:, :o]
        if self.root_channels:
            rc = list(self.root_channels)
            tails = tails.clone()
            heads = heads.clone()
            tails[:, :, :, rc] = tails[:, :, :, rc] - tails[:, :, :1, rc]
            heads[:, :, :, rc] = heads[:, :, :, rc] - heads[:, :, :1, rc]
        return tails, heads

    @property
    def _has_junction(self) -> bool:
        return self.junction_weight > 0 and self.overlap > 0 and self.num_segments > 1

    def _junction_windows(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Frame differences of the tails ``x_k[L-o:]`` and heads ``x_k+1[:o]`` (order 2: and their differences)."""
        L, o = self.segment_length, self.overlap
        tails, heads = x[:, :-1, L - o :], x[:, 1:, :o]
        first = (tails.diff(dim=2), heads.diff(dim=2))
        if self.junction_order == 1:
            return first
        second = (first[0].diff(dim=2), first[1].diff(dim=2))
        return torch.cat([first[0], second[0]], dim=2), torch.cat([first[1], second[1]], dim=2)

    def _reference(self, w_ref: torch.Tensor | None) -> torch.Tensor:
        K = self.num_segments
        if w_ref is None:
            return torch.linspace(0.0, 1.0, K, dtype=torch.float64)
        w_ref = torch.as_tensor(w_ref, dtype=torch.float64)
        if w_ref.shape not in ((K,), (self.batch_size, K)):
            raise ValueError(f"`w_ref` must be (K,) or (B, K) = ({K},) or {(self.batch_size, K)}, "
                             f"got {tuple(w_ref.shape)}.")
        return w_ref

    def _pin_tensors(self, w: torch.Tensor) -> tuple[list[int], torch.Tensor]:
        idx = sorted(self.pins)
        return idx, _to_device(torch.tensor([self.pins[k] for k in idx], dtype=w.dtype), w.device)

    def _check_w(self, w: torch.Tensor) -> torch.Tensor:
        if w.shape != (self.batch_size, self.num_segments):
            raise ValueError(f"`w` must be (batch, segments) = {(self.batch_size, self.num_segments)}, "
                             f"got {tuple(w.shape)}.")
        return w

    def free_mask(self) -> torch.Tensor:
        """(K,) bool: True where a weight is a free variable (not hard-pinned)."""
        mask = torch.ones(self.num_segments, dtype=torch.bool)
        if self.pin_weight is None:
            mask[list(self.pins)] = False
        return mask

    def __repr__(self) -> str:
        return (f"MixingProblem(batch={self.batch_size}, segments={self.num_segments}, "
                f"length={self.segment_length}, overlap={self.overlap}, prediction_type={self.prediction_type!r},"
                f" guidance_scale={self.guidance_scale}, lam={self.lam}, pins={self.pins})")


def _check_linear(linear, batch_size: int, num_segments: int) -> torch.Tensor:
    """A linear term's coefficients as (B, K) float64 on the host; finite."""
    linear = torch.as_tensor(linear).detach().to(device="cpu", dtype=torch.float64)
    if tuple(linear.shape) not in ((num_segments,), (batch_size, num_segments)):
        raise ValueError(f"`linear` must be (K,) or (B, K) = ({num_segments},) or {(batch_size, num_segments)}, "
                         f"got {tuple(linear.shape)}.")
    if not torch.isfinite(linear).all():
        raise ValueError("`linear` contains NaN or inf.")
    return linear.expand(batch_size, num_segments).clone()


def _is_one(coef: torch.Tensor) -> bool:
    """Whether a host coefficient is 1 everywhere (the map it scales is the identity)."""
    return bool((coef == 1).all())


def _is_uniform(coef: torch.Tensor) -> bool:
    """Whether a host coefficient holds one value (0-dim, or (B,) all equal)."""
    flat = coef.reshape(-1)
    return flat.numel() == 1 or bool((flat == flat[0]).all())


def _factor(coef: torch.Tensor, like: torch.Tensor) -> float | torch.Tensor:
    """A host coefficient, 0-dim or (B,), ready to multiply ``like`` (B, ...).

    A Python float when it holds one value (the sampler's case: one timestep for the batch), so that nothing is
    copied to the device; else a (B, 1, ...) tensor in ``like``'s dtype on its device (`_to_device`). Either
    way the product is that of the coefficient rounded to ``like``'s dtype.
    """
    if _is_uniform(coef):
        return float(coef.reshape(-1)[0])
    return _to_device(coef.to(like.dtype), like.device).reshape(coef.shape + (1,) * (like.dim() - coef.dim()))


def _to_device(t: torch.Tensor, device: torch.device | str) -> torch.Tensor:
    """A small host tensor on ``device``; to CUDA from pinned memory without blocking.

    A copy from pageable memory would wait for the device's queued work (a host sync); this one does not.
    """
    device = torch.device(device)
    if device.type == "cpu" or t.device.type != "cpu":
        return t.to(device)
    if device.type == "cuda":
        return t.pin_memory().to(device, non_blocking=True)
    return t.to(device)


def _align_roots_(t: torch.Tensor, channels: Sequence[int], frame_dim: int) -> torch.Tensor:
    """Subtract the first frame (along ``frame_dim``) from the root ``channels`` (axis ``frame_dim + 1``), in place.

    The operator ``R`` of the overlap cost, applied by runs of consecutive channels (views, no index tensors).
    """
    runs: list[list[int]] = []
    for c in sorted(set(channels)):
        if runs and c == runs[-1][-1] + 1:
            runs[-1].append(c)
        else:
            runs.append([c])
    for run in runs:
        view = t.narrow(frame_dim + 1, run[0], len(run))
        view.sub_(view.narrow(frame_dim, 0, 1).clone())
    return t


def _pair_gram(coefficients: tuple[torch.Tensor, torch.Tensor],
               base: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """Gram (B, K-1, 3, 3) of ``[b_k, -e_k+1, r_k] / sqrt(m)`` for ``w_k b_k - w_k+1 e_k+1 + r_k`` per pair."""
    (b, e_head), (tail0, head0) = coefficients, base
    vecs = torch.stack([b, -e_head, tail0 - head0], dim=2).flatten(3)  # (B, K-1, 3, m)
    return torch.einsum("bkin,bkjn->bkij", vecs, vecs).to(torch.float64) / vecs.shape[-1]


def _check_junction(order: int, weight: float, overlap: int) -> int:
    if order not in JUNCTION_ORDERS:
        raise ValueError(f"`junction_order` must be one of {JUNCTION_ORDERS}, got {order!r}.")
    if float(weight) > 0 and 0 < int(overlap) <= order:
        raise ValueError(f"`junction_weight > 0` with `junction_order={order}` needs overlap > {order} frames "
                         f"(differences inside the shared frames), got overlap {overlap}.")
    return int(order)


def _seg(w: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """(B, K) weights broadcast against (B, K, L, *F)."""
    return w.to(like.dtype).reshape(w.shape + (1,) * (like.dim() - 2))


def _check_states(x_t, uncond, source, target, check_finite: bool = True) -> None:
    if x_t.dim() < 3:
        raise ValueError(f"`x_t` must be (batch, segments, length, *features), got {tuple(x_t.shape)}.")
    for name, t in (("uncond", uncond), ("source", source), ("target", target)):
        if t.shape != x_t.shape:
            raise ValueError(f"`{name}` must have the shape of `x_t` {tuple(x_t.shape)}, got {tuple(t.shape)}.")
        if check_finite and not torch.isfinite(t).all():
            raise ValueError(f"`{name}` contains NaN or inf.")


def _check_root_channels(root_channels: Sequence[int], x_t: torch.Tensor) -> tuple[int, ...]:
    channels = tuple(int(c) for c in root_channels)
    if channels and x_t.dim() < 4:
        raise ValueError("`root_channels` needs a feature axis: `x_t` must be (batch, segments, length, channels).")
    for c in channels:
        if not 0 <= c < x_t.shape[3]:
            raise ValueError(f"root channel {c} is out of range for {x_t.shape[3]} channels.")
    return channels


def _noise_level(prediction_type, alpha_bar, sigma, batch_size) -> NoiseLevel:
    if prediction_type == "flow":
        if sigma is None:
            raise ValueError('`prediction_type="flow"` needs `sigma=` (the flow noise level), not `alpha_bar`.')
        return NoiseLevel.from_flow_sigma(_per_batch(sigma, batch_size, "sigma"))
    if alpha_bar is None:
        raise ValueError(f"`prediction_type={prediction_type!r}` needs `alpha_bar=`.")
    return NoiseLevel.from_alpha_bar(_per_batch(alpha_bar, batch_size, "alpha_bar"))


def _per_batch(value, batch_size: int, name: str) -> torch.Tensor:
    """A float or (B,) value as a float64 (B,) tensor."""
    t = torch.as_tensor(value, dtype=torch.float64).detach().cpu()
    if t.dim() == 0:
        t = t.expand(batch_size)
    if t.shape != (batch_size,):
        raise ValueError(f"`{name}` must be a float or a ({batch_size},) tensor, got shape {tuple(t.shape)}.")
    if not torch.isfinite(t).all():
        raise ValueError(f"`{name}` must be finite, got {t.tolist()}.")
    return t.clone()
