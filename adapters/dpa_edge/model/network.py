"""EDGE's DanceDecoder (Tseng et al. 2023), re-implemented from its architecture, as a diffusers model.

A FiLM transformer decoder over motion frames, conditioned through cross-attention on a 2-layer encoded
condition sequence (plus 2 time tokens) and through FiLM on the timestep embedding plus a pooled condition.
Parameter and buffer names follow EDGE's state dict, so an original EDGE checkpoint loads strictly
(`dpa_edge.model.checkpoint`). Two conditionings:

- EDGE's own: a per-frame feature sequence (B, L, cond_feature_dim), e.g. 4800-d Jukebox or 35-d librosa;
- the M-DPA paper's style classes: a class id (B,) embedded to the latent width and broadcast to the L frame
  tokens before the same condition encoder, so every EDGE module keeps its shape.

Either way the unconditional output is EDGE's learned null (`null_cond_embed` replaces the encoded condition
tokens and `null_cond_hidden` the pooled condition), selected per item by `keep_mask` or drawn with
`cond_drop_prob` (1.0: all unconditional).

Optionally (`sigma_data` set; EDGE: off) the network is preconditioned as in EDM (Karras et al. 2022), written
for the variance-preserving cosine schedule ``x_t = a x0 + s eps``: ``x0 = c_skip x_t + c_out net(c_in x_t)``
with ``c_in = 1/r``, ``c_skip = a sigma_d^2 / r^2``, ``c_out = s sigma_d / r``, ``r^2 = a^2 sigma_d^2 + s^2``.
The output is still x0; at low noise it starts from the identity instead of having to learn it, which a small
model trained for minutes otherwise does not (its x0 error exceeded the noise it was given).

Notation: B batch, L frames, D latent width (`latent_dim`), F motion features (`nfeats`).
"""

from __future__ import annotations

import math

import torch
from diffusers.configuration_utils import ConfigMixin, register_to_config
from diffusers.models.modeling_utils import ModelMixin
from torch import nn
from torch.nn import functional as F  # noqa: N812

__all__ = ["DanceDecoder", "RotaryEmbedding", "cosine_alphas_cumprod"]


def cosine_alphas_cumprod(num_train_timesteps: int = 1000) -> torch.Tensor:
    """EDGE's cosine schedule (diffusers' ``squaredcos_cap_v2``): alpha-bar of each of the training steps."""
    steps = torch.arange(num_train_timesteps + 1, dtype=torch.float64) / num_train_timesteps
    alpha_bar = torch.cos((steps + 0.008) / 1.008 * math.pi / 2) ** 2
    betas = (1 - alpha_bar[1:] / alpha_bar[:-1]).clamp(max=0.999)
    return torch.cumprod(1 - betas, dim=0).float()

ROTARY_THETA = 10000.0
"""Base of the rotary frequencies (EDGE uses rotary-embedding-torch's default)."""


class RotaryEmbedding(nn.Module):
    """Rotary position embedding over the last dimension, adjacent channel pairs rotated together.

    ``freqs[i] = theta ** (-2i / dim)`` for i < dim/2, each repeated twice (interleaved), applied at positions
    0..n-1 along dim -2: ``x * cos + rotate_half(x) * sin``. EDGE applies it to the full hidden state.
    """

    def __init__(self, dim: int, theta: float = ROTARY_THETA) -> None:
        super().__init__()
        if dim <= 0 or dim % 2:
            raise ValueError(f"`dim` must be a positive even number, got {dim}")
        exponents = torch.arange(0, dim, 2, dtype=torch.float32) / dim
        self.register_buffer("freqs", 1.0 / theta**exponents)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Rotate `x` (..., n, dim) by the angles of positions 0..n-1.

        In a compiled model the angles are traced (no cache) and the rotation is the real product, which the
        compiler fuses; eagerly, the cached rotation and the complex product (equal within float rounding).
        """
        if torch.compiler.is_compiling():
            angles = self._angles(x.shape[-2], x.device)
            return x * angles.cos().to(x.dtype) + _rotate_half(x) * angles.sin().to(x.dtype)
        cos, sin, turn = self._rotation(x.shape[-2], x.device, x.dtype)
        if turn is not None:  # each pair (a, b) as a + ib times e^(i angle): the same rotation in one product
            return torch.view_as_real(torch.view_as_complex(x.unflatten(-1, (-1, 2))) * turn).flatten(-2)
        return x * cos + _rotate_half(x) * sin

    def _rotation(self, n: int, device: torch.device,
                  dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """The rotation of positions 0..n-1: cos and sin of its angles (n, dim), e^(i angle) (n, dim/2).

        The last is None where `dtype` has no complex type (float32 and float64 have); kept per length, device and
        dtype asked.
        """
        key = (n, device, dtype, self.freqs.data_ptr(), self.freqs._version)
        cache = self.__dict__.setdefault("_rotations", {})
        if key not in cache:
            angles = self._angles(n, device)
            half = angles[:, ::2]
            turn = torch.polar(torch.ones_like(half), half).to(dtype.to_complex()) if dtype in (
                torch.float32, torch.float64) else None
            cache[key] = (angles.cos().to(dtype), angles.sin().to(dtype), turn)
        return cache[key]

    def _angles(self, n: int, device: torch.device) -> torch.Tensor:
        """The angles (n, dim) of positions 0..n-1, each pair's frequency repeated twice."""
        positions = torch.arange(n, device=device, dtype=self.freqs.dtype)
        return torch.repeat_interleave(positions[:, None] * self.freqs.to(device), 2, dim=-1)


def _rotate_half(x: torch.Tensor) -> torch.Tensor:
    """Map each adjacent channel pair (a, b) to (-b, a)."""
    pairs = x.unflatten(-1, (-1, 2))
    return torch.stack((-pairs[..., 1], pairs[..., 0]), dim=-1).flatten(-2)


class SinusoidalPosEmb(nn.Module):
    """Sinusoidal timestep embedding ``cat(sin(t f), cos(t f))`` with ``f_i = 10000^(-i/(dim/2 - 1))``."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        """Embed floating-point timesteps (B,) to (B, dim), in their dtype."""
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, device=t.device) * -(math.log(10000.0) / (half - 1)))
        angles = t[:, None] * freqs.to(t.dtype)[None, :]
        return torch.cat((angles.sin(), angles.cos()), dim=-1)


class DenseFiLM(nn.Module):
    """FiLM parameters from the time/condition vector: ``Linear(Mish(t))`` split into (scale, shift)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.block = nn.Sequential(nn.Mish(), nn.Linear(dim, dim * 2))

    def forward(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Map (B, D) to a (scale, shift) pair, each (B, 1, D)."""
        scale, shift = self.block(t)[:, None, :].chunk(2, dim=-1)
        return scale, shift


def _add_film(x: torch.Tensor, h: torch.Tensor, scale_shift: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """The residual ``x + film(h)`` with the feature-wise affine ``film(h) = (scale + 1) * h + shift``."""
    scale, shift = scale_shift
    return torch.addcmul(x + shift, h, scale + 1)


def _rows(scale_shift: tuple[torch.Tensor, torch.Tensor], index: torch.Tensor | None) -> tuple[torch.Tensor, ...]:
    """FiLM parameters of distinct rows, item b taking row ``index[b]`` (None: as they are)."""
    return scale_shift if index is None else tuple(p.index_select(0, index) for p in scale_shift)


class RotaryEncoderLayer(nn.Module):
    """Pre-norm transformer encoder layer whose self-attention sees rotary-rotated queries and keys.

    ``x += SA(q=k=rot(n1(x)), v=n1(x)); x += FF(n2(x))``, GELU feed-forward, as EDGE's condition encoder.
    """

    def __init__(self, dim: int, num_heads: int, ff_size: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = nn.MultiheadAttention(dim, num_heads, dropout=dropout, batch_first=True)
        self.linear1 = nn.Linear(dim, ff_size)
        self.dropout = nn.Dropout(dropout)
        self.linear2 = nn.Linear(ff_size, dim)
        self.norm1 = nn.LayerNorm(dim)
        self.norm2 = nn.LayerNorm(dim)
        self.dropout1 = nn.Dropout(dropout)
        self.dropout2 = nn.Dropout(dropout)
        self.rotary = RotaryEmbedding(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Encode tokens (B, n, D)."""
        h = self.norm1(x)
        qk = self.rotary(h)
        x = x + self.dropout1(_attention(self.self_attn, qk, qk, h, None))
        h = self.norm2(x)
        return x + self.dropout2(self.linear2(self.dropout(F.gelu(self.linear1(h)))))


class FiLMDecoderLayer(nn.Module):
    """Pre-norm decoder layer: self-attention, cross-attention on the condition memory, feed-forward.

    Each sub-block's output is FiLM-modulated by the time/condition vector before the residual add;
    queries and keys (not values) are rotary-rotated, memory positions counted from 0.
    """

    def __init__(self, dim: int, num_heads: int, ff_size: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = nn.MultiheadAttention(dim, num_heads, dropout=dropout, batch_first=True)
        self.multihead_attn = nn.MultiheadAttention(dim, num_heads, dropout=dropout, batch_first=True)
        self.linear1 = nn.Linear(dim, ff_size)
        self.dropout = nn.Dropout(dropout)
        self.linear2 = nn.Linear(ff_size, dim)
        self.norm1 = nn.LayerNorm(dim)
        self.norm2 = nn.LayerNorm(dim)
        self.norm3 = nn.LayerNorm(dim)
        self.dropout1 = nn.Dropout(dropout)
        self.dropout2 = nn.Dropout(dropout)
        self.dropout3 = nn.Dropout(dropout)
        self.film1 = DenseFiLM(dim)
        self.film2 = DenseFiLM(dim)
        self.film3 = DenseFiLM(dim)
        self.rotary = RotaryEmbedding(dim)

    def forward(self, x: torch.Tensor, memory: torch.Tensor, t: torch.Tensor,
                index: torch.Tensor | None = None) -> torch.Tensor:
        """Decode frame tokens (B, L, D) given the memory tokens and the FiLM vector.

        The memory (N, M, D) and the FiLM vector (N, D) are given per distinct condition, item b reading row
        ``index[b]`` (None: N = B, row b).
        """
        h = self.norm1(x)
        qk = self.rotary(h)
        x = _add_film(x, self.dropout1(_attention(self.self_attn, qk, qk, h, None)), _rows(self.film1(t), index))
        h = self.norm2(x)
        crossed = _attention(self.multihead_attn, self.rotary(h), self.rotary(memory), memory, index)
        x = _add_film(x, self.dropout2(crossed), _rows(self.film2(t), index))
        h = self.norm3(x)
        fed = self.dropout3(self.linear2(self.dropout(F.gelu(self.linear1(h)))))
        return _add_film(x, fed, _rows(self.film3(t), index))


def _attention(attn: nn.MultiheadAttention, query: torch.Tensor, key: torch.Tensor, value: torch.Tensor,
               index: torch.Tensor | None) -> torch.Tensor:
    """``attn(query, key, value)`` (batch first, no mask), keys and values projected once per distinct memory.

    Query (B, n, D); key and value (N, M, D), item b attending to row ``index[b]`` (None: N = B, row b). The
    projections, scaled dot product and attention dropout of `nn.MultiheadAttention`, with its parameters, written
    out (on a CPU, at these sizes, faster than the fused kernel).
    """
    heads, dim = attn.num_heads, query.shape[-1]
    (w_q, w_k, w_v), (b_q, b_k, b_v) = attn.in_proj_weight.chunk(3), attn.in_proj_bias.chunk(3)
    scale = (dim // heads) ** -0.5  # 1 / sqrt(d), folded into the query's projection
    if key is query:  # self-attention: the query's and the key's projections in one product
        q, k = F.linear(query, torch.cat((w_q * scale, w_k)), torch.cat((b_q * scale, b_k))).chunk(2, dim=-1)
    else:
        q, k = F.linear(query, w_q * scale, b_q * scale), F.linear(key, w_k, b_k)
    q, k, v = (a.unflatten(-1, (heads, -1)).transpose(1, 2) for a in (q, k, F.linear(value, w_v, b_v)))
    if index is not None:
        k, v = k.index_select(0, index), v.index_select(0, index)
    weights = (q @ k.transpose(-1, -2)).softmax(dim=-1)
    out = F.dropout(weights, attn.dropout, training=attn.training) @ v
    return attn.out_proj(out.transpose(1, 2).flatten(-2))


def _distinct_conditions(ids: torch.Tensor, keep: torch.Tensor,
                         t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The distinct (kept, class, t) of a batch: ``(ids, keep, t, index)`` of N rows, item b = row index[b].

    Items not kept are one condition whatever their class (the null replaces it).
    """
    dtype = t.dtype if t.is_floating_point() else torch.long  # exact for the flags, the class ids and t
    rows = torch.stack((keep.to(dtype), torch.where(keep, ids, -1).to(dtype), t.to(dtype)), dim=-1)
    _, index = torch.unique(rows, dim=0, return_inverse=True)
    positions = torch.arange(len(index), device=index.device)
    first = torch.full((int(index.max()) + 1,), len(index), dtype=torch.long, device=index.device)
    first = first.scatter_reduce(0, index, positions, reduce="amin")
    return ids[first], keep[first], t[first], index


class DecoderStack(nn.Module):
    """The decoder layers applied in turn (a module so that the state-dict keys read `stack.{i}`)."""

    def __init__(self, layers: list[FiLMDecoderLayer]) -> None:
        super().__init__()
        self.stack = nn.ModuleList(layers)

    def forward(self, x: torch.Tensor, memory: torch.Tensor, t: torch.Tensor,
                index: torch.Tensor | None = None) -> torch.Tensor:
        """Run every layer on (B, L, D) (`FiLMDecoderLayer.forward`'s arguments)."""
        for layer in self.stack:
            x = layer(x, memory, t, index)
        return x


class DanceDecoder(ModelMixin, ConfigMixin):
    """EDGE's x0-predicting motion denoiser, conditioned on a feature sequence or on a style class.

    Defaults are EDGE's sizes (49,464,471 parameters with 4800-d features, 47,024,791 with 35-d).

    Args:
        nfeats: motion features per frame F (151 = EDGE's 24 joints, 139 = the paper's 22).
        seq_len: the longest number of frames L (EDGE: 150 = 5 s at 30 fps); sets `null_cond_embed`.
        latent_dim: transformer width D (even, divisible by `num_heads`).
        ff_size: feed-forward width.
        num_layers: decoder layers (the condition encoder always has 2).
        num_heads: attention heads.
        dropout: dropout probability in every attention and feed-forward block.
        cond_feature_dim: width of EDGE's per-frame condition features; ``None`` for a class model.
        num_classes: number of style classes of a class-conditioned model; ``None`` for EDGE's features.
            Exactly one of `cond_feature_dim` and `num_classes` is set.
        sigma_data: std of the (normalised) training data for the EDM preconditioning of the module
            docstring, over EDGE's cosine schedule of `num_train_timesteps`; ``None`` (EDGE) outputs the
            network's x0 directly.
        num_train_timesteps: length of the cosine schedule the preconditioning reads (EDGE: 1000).
    """

    @register_to_config
    def __init__(
        self,
        nfeats: int = 151,
        seq_len: int = 150,
        latent_dim: int = 512,
        ff_size: int = 1024,
        num_layers: int = 8,
        num_heads: int = 8,
        dropout: float = 0.1,
        cond_feature_dim: int | None = 4800,
        num_classes: int | None = None,
        sigma_data: float | None = None,
        num_train_timesteps: int = 1000,
    ) -> None:
        super().__init__()
        _check_sizes(nfeats, seq_len, latent_dim, ff_size, num_layers, num_heads, dropout)
        _check_conditioning(cond_feature_dim, num_classes)
        if sigma_data is not None:
            if not (isinstance(sigma_data, float | int) and math.isfinite(sigma_data) and sigma_data > 0):
                raise ValueError(f"`sigma_data` must be a positive number or None, got {sigma_data!r}")
            # Not in the state dict: EDGE's keys stay exact, and the schedule is a function of the config.
            self.register_buffer("alphas_cumprod", cosine_alphas_cumprod(num_train_timesteps), persistent=False)
        d = latent_dim
        self.null_cond_embed = nn.Parameter(torch.randn(1, seq_len, d))
        self.null_cond_hidden = nn.Parameter(torch.randn(1, d))
        self.rotary = RotaryEmbedding(d)  # EDGE keeps one at the top level too (only its layers' are used)
        self.time_mlp = nn.Sequential(SinusoidalPosEmb(d), nn.Linear(d, d * 4), nn.Mish())
        self.to_time_cond = nn.Sequential(nn.Linear(d * 4, d))
        self.to_time_tokens = nn.Sequential(nn.Linear(d * 4, d * 2))
        self.norm_cond = nn.LayerNorm(d)
        self.input_projection = nn.Linear(nfeats, d)
        self.cond_encoder = nn.Sequential(*(RotaryEncoderLayer(d, num_heads, ff_size, dropout) for _ in range(2)))
        if num_classes is None:
            self.cond_projection = nn.Linear(cond_feature_dim, d)
        else:
            self.class_embedding = nn.Embedding(num_classes, d)
        self.non_attn_cond_projection = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        layers = [FiLMDecoderLayer(d, num_heads, ff_size, dropout) for _ in range(num_layers)]
        self.seqTransDecoder = DecoderStack(layers)  # noqa: N815 - EDGE's state-dict name
        self.final_layer = nn.Linear(d, nfeats)

    @property
    def is_class_conditional(self) -> bool:
        """Whether the condition is a style class id (else EDGE's feature sequence)."""
        return self.config.num_classes is not None

    def forward(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        cond: torch.Tensor,
        cond_drop_prob: float = 0.0,
        keep_mask: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Predict the clean motion x0 from the noisy motion `x` at timesteps `t`.

        Args:
            x: (B, L, nfeats) noisy motion, L <= `seq_len`.
            t: (B,) or scalar integer timesteps 0..999 (the raw index, as EDGE).
            cond: (B, L, cond_feature_dim) features, or (B,) long class ids in [0, num_classes). Entries
                of items with `keep_mask` False are ignored (they may hold anything, e.g. NaN or -1).
            cond_drop_prob: probability of replacing an item's condition by the learned null (EDGE trains
                with 0.25); 1.0 gives the unconditional output.
            keep_mask: optional (B,) bool, False = unconditional for that item; combined (and) with the
                random drop.
            generator: random source for the drop when 0 < `cond_drop_prob` < 1.

        Returns:
            (B, L, nfeats) predicted x0.
        """
        cond, keep, t, index = self._inputs(x, t, cond, cond_drop_prob, keep_mask, generator)
        return self._denoise(x, cond, keep, t, index)

    @torch.compiler.disable
    def _inputs(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor, cond_drop_prob: float,
                keep_mask: torch.Tensor | None, generator: torch.Generator | None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """`forward`'s inputs checked, and for a class model its distinct conditions: ``(cond, keep, t, index)``.

        The checks and the distinct conditions read data-dependent values and sizes, so they run eagerly even in a
        compiled model (`torch.compiler.disable`); `_denoise`, all the tensor work, compiles as one graph.
        """
        batch, frames = self._check_x(x)
        t = _check_timesteps(t, batch)
        keep = _keep_mask(keep_mask, cond_drop_prob, batch, x.device, generator)
        if self.config.sigma_data is not None:
            _check_preconditioning_steps(t, self.alphas_cumprod.shape[0])
        if not self.is_class_conditional:
            return self._condition_features(cond, keep_mask, batch, frames), keep, t, None
        # A class token is repeated over the frames, so the encoder's output is that of one token, and the whole
        # condition path depends on (kept, class, t) only: it runs once per distinct triple.
        ids = _check_class_ids(cond, _given(keep_mask, batch, x.device), batch, self.config.num_classes)
        return _distinct_conditions(ids, keep, t)

    def _denoise(self, x: torch.Tensor, cond: torch.Tensor, keep: torch.Tensor, t: torch.Tensor,
                 index: torch.Tensor | None) -> torch.Tensor:
        """x0 from `_inputs`' output: `cond` the class ids (N,) of the distinct conditions, or (B, L, C) features."""
        frames = x.shape[1]
        if self.is_class_conditional:
            cond_tokens = self.class_embedding(cond)[:, None, :]
        else:
            cond_tokens = self.cond_projection(cond)
        film_vector, memory = self._condition(cond_tokens, keep, t, frames, x.dtype)
        if self.config.sigma_data is None:  # EDGE: the network's output is x0
            return self.final_layer(self.seqTransDecoder(self.input_projection(x), memory, film_vector, index))
        c_in, c_skip, c_out = self._preconditioning(t if index is None else t[index], x.dtype)
        hidden = self.seqTransDecoder(self.input_projection(c_in * x), memory, film_vector, index)
        return c_skip * x + c_out * self.final_layer(hidden)

    def _condition(self, cond_tokens: torch.Tensor, keep: torch.Tensor, t: torch.Tensor, frames: int,
                   dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
        """The FiLM vector (N, D) and the cross-attention memory (N, L + 2, D) of N conditions and timesteps."""
        cond_tokens = self.cond_encoder(cond_tokens).expand(-1, frames, -1)
        cond_tokens = torch.where(keep[:, None, None], cond_tokens, self.null_cond_embed[:, :frames].to(dtype))
        cond_hidden = self.non_attn_cond_projection(cond_tokens.mean(dim=-2))
        cond_hidden = torch.where(keep[:, None], cond_hidden, self.null_cond_hidden.to(dtype))
        t_hidden = self.time_mlp(t.to(self.dtype))
        film_vector = self.to_time_cond(t_hidden) + cond_hidden
        t_tokens = self.to_time_tokens(t_hidden).unflatten(-1, (2, -1))
        return film_vector, self.norm_cond(torch.cat((cond_tokens, t_tokens), dim=-2))

    def _preconditioning(self, t: torch.Tensor, dtype: torch.dtype) -> tuple[torch.Tensor, ...]:
        """EDM's (c_in, c_skip, c_out) at timesteps t (B,), each (B, 1, 1)."""
        sigma_data = self.config.sigma_data
        alpha_bar = self.alphas_cumprod.to(t.device)[t.long()].double()[:, None, None]
        a, s2, sd2 = alpha_bar.sqrt(), 1.0 - alpha_bar, sigma_data**2
        r = (alpha_bar * sd2 + s2).sqrt()
        return tuple(c.to(dtype) for c in (1.0 / r, a * sd2 / r**2, s2.sqrt() * sigma_data / r))

    def guided_forward(
        self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor, guidance_weight: float
    ) -> torch.Tensor:
        """EDGE's classifier-free guidance: ``unc + (cond - unc) * guidance_weight``, in one batched call."""
        batch = x.shape[0]
        t = _check_timesteps(t, batch)
        keep = torch.cat((torch.ones(batch, dtype=torch.bool), torch.zeros(batch, dtype=torch.bool)))
        both = self(torch.cat((x, x)), torch.cat((t, t)), torch.cat((cond, cond)), keep_mask=keep.to(x.device))
        conditioned, unconditioned = both.chunk(2)
        return unconditioned + (conditioned - unconditioned) * guidance_weight

    def _check_x(self, x: torch.Tensor) -> tuple[int, int]:
        """Validate the noisy motion and return (B, L)."""
        nfeats, seq_len = self.config.nfeats, self.config.seq_len
        if x.dim() != 3 or x.shape[-1] != nfeats:
            raise ValueError(f"`x` must be (batch, frames, {nfeats}), got {tuple(x.shape)}")
        if not 1 <= x.shape[1] <= seq_len:
            raise ValueError(f"`x` must have 1 to seq_len={seq_len} frames, got {x.shape[1]}")
        return x.shape[0], x.shape[1]

    def _condition_features(
        self, cond: torch.Tensor, keep_mask: torch.Tensor | None, batch: int, frames: int
    ) -> torch.Tensor:
        """EDGE's feature condition checked, the ignored items' zeroed: (B, L, cond_feature_dim), to project."""
        width = self.config.cond_feature_dim
        if cond.dim() != 3 or tuple(cond.shape) != (batch, frames, width):
            raise ValueError(
                f"`cond` must be (batch, frames, cond_feature_dim) = ({batch}, {frames}, {width}) "
                f"to match `x`, got {tuple(cond.shape)}"
            )
        given = _given(keep_mask, batch, cond.device)
        features = torch.where(given[:, None, None], cond, torch.zeros((), dtype=cond.dtype, device=cond.device))
        return features.to(self.input_projection.weight.dtype)


def _check_preconditioning_steps(t: torch.Tensor, num_steps: int) -> None:
    """Refuse timesteps the preconditioning cannot read: not integers in [0, num_steps)."""
    if t.is_floating_point() or (t < 0).any() or (t >= num_steps).any():
        raise ValueError(f"`t` must hold integer timesteps in [0, {num_steps}) for the preconditioning, "
                         f"got {t.tolist()}")


def _given(keep_mask: torch.Tensor | None, batch: int, device: torch.device) -> torch.Tensor:
    """The items whose condition is read (checked): all, or those of the explicit keep mask."""
    return torch.ones(batch, dtype=torch.bool, device=device) if keep_mask is None else keep_mask.to(device)


def _check_sizes(
    nfeats: int, seq_len: int, latent_dim: int, ff_size: int, num_layers: int, num_heads: int, dropout: float
) -> None:
    """Refuse model sizes that cannot build."""
    for name, value in (
        ("nfeats", nfeats), ("seq_len", seq_len), ("latent_dim", latent_dim), ("ff_size", ff_size),
        ("num_layers", num_layers), ("num_heads", num_heads),
    ):  # fmt: skip
        if not isinstance(value, int) or value < 1:
            raise ValueError(f"`{name}` must be a positive int, got {value!r}")
    if latent_dim % num_heads or latent_dim % 2 or latent_dim < 4:
        raise ValueError(f"`latent_dim` must be even, >= 4 and divisible by `num_heads`={num_heads}, got {latent_dim}")
    if not 0.0 <= dropout < 1.0:
        raise ValueError(f"`dropout` must be in [0, 1), got {dropout}")


def _check_conditioning(cond_feature_dim: int | None, num_classes: int | None) -> None:
    """Require exactly one conditioning: a feature width or a number of classes."""
    if (cond_feature_dim is None) == (num_classes is None):
        raise ValueError(
            "set exactly one of `cond_feature_dim` (EDGE's per-frame features) and `num_classes` (style "
            f"classes; then pass cond_feature_dim=None), got cond_feature_dim={cond_feature_dim}, "
            f"num_classes={num_classes}"
        )
    value, name = (cond_feature_dim, "cond_feature_dim") if num_classes is None else (num_classes, "num_classes")
    if not isinstance(value, int) or value < 1:
        raise ValueError(f"`{name}` must be a positive int, got {value!r}")


def _check_timesteps(t: torch.Tensor, batch: int) -> torch.Tensor:
    """Return the timesteps as a (B,) tensor (a scalar is broadcast)."""
    t = torch.as_tensor(t)
    if t.dim() == 0:
        t = t.expand(batch)
    if tuple(t.shape) != (batch,):
        raise ValueError(f"`t` must be a scalar or ({batch},) to match `x`, got {tuple(t.shape)}")
    return t


def _keep_mask(
    keep_mask: torch.Tensor | None,
    cond_drop_prob: float,
    batch: int,
    device: torch.device,
    generator: torch.Generator | None,
) -> torch.Tensor:
    """Combine the explicit keep mask with EDGE's random condition drop into one (B,) bool mask."""
    if not 0.0 <= cond_drop_prob <= 1.0:
        raise ValueError(f"`cond_drop_prob` must be in [0, 1], got {cond_drop_prob}")
    if keep_mask is None:
        keep = torch.ones(batch, dtype=torch.bool, device=device)
    elif keep_mask.dtype != torch.bool or tuple(keep_mask.shape) != (batch,):
        raise ValueError(
            f"`keep_mask` must be a ({batch},) bool tensor, got {keep_mask.dtype} {tuple(keep_mask.shape)}"
        )
    else:
        keep = keep_mask.to(device)
    if cond_drop_prob == 1.0:
        return torch.zeros_like(keep)
    if cond_drop_prob > 0.0:
        draw = torch.rand(batch, generator=generator, device=device if generator is None else generator.device)
        keep = keep & (draw.to(device) >= cond_drop_prob)
    return keep


def _check_class_ids(cond: torch.Tensor, given: torch.Tensor, batch: int, num_classes: int) -> torch.Tensor:
    """Validate class ids (B,) of the items whose condition is used; ignored items map to class 0."""
    if cond.dtype not in (torch.int64, torch.int32, torch.int16, torch.int8, torch.uint8):
        raise TypeError(f"`cond` must hold integer class ids for a class-conditioned model, got {cond.dtype}")
    if tuple(cond.shape) != (batch,):
        raise ValueError(f"`cond` must be ({batch},) class ids to match `x`, got {tuple(cond.shape)}")
    used = cond[given]
    bad = used[(used < 0) | (used >= num_classes)]
    if bad.numel():
        raise ValueError(f"class id {int(bad[0])} out of range: valid ids are 0..{num_classes - 1}")
    return torch.where(given, cond.long(), torch.zeros((), dtype=torch.long, device=cond.device))


DanceDecoder.__module__ = "dpa_edge.model"  # its public path: a saved pipeline's model_index.json names it so
