"""Glue between `DanceDecoder` and the core's `LongRangeSampler`: the ``model_fn`` and its null condition.

The sampler stacks the null, source and target conditions along dim 0 and calls ``model_fn(x, t, cond)``
once per step. The null condition is a marker that the ``model_fn`` turns into EDGE's learned null
(``keep_mask`` False), never an extra class or feature value:

- class-conditioned models: a long class id per item, `NULL_CLASS` (-1) meaning unconditional;
- feature-conditioned models: a (L, cond_feature_dim) feature window per item, an all-NaN window meaning
  unconditional (NaN is never a valid feature, and the model ignores a dropped item's values).

`null_condition(model)` builds the right marker for a model.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from dpa_edge.generation.preset import SamplingPreset, edge_preset, edge_scheduler
from dpa_edge.model.compile import autocast, check_motion_model
from dpa_edge.model.network import DanceDecoder
from dpa_edge.model.representation import ROOT_CHANNELS, MinMaxNormalizer, rotation_projection, sampler_root_channels
from dpa_guidance.scheduler_step import guarded_step
from dpa_guidance.stitching import DEFAULT_STITCHING as CORE_DEFAULT_STITCHING

DEFAULT_STITCHING = CORE_DEFAULT_STITCHING
"""How `dpa-motion`, the evaluation and `edge_sampling_preset` stitch the mixed predictions: the core's default,
cross-faded with a raised cosine (`dpa_guidance.stitching.DEFAULT_STITCHING`); ``"copy"`` is EDGE's own and jolts
at every seam (docs/findings.md)."""

CPU_MODEL_CALL_SEGMENTS = 128
"""The most segment passes per model call on a CPU, `edge_sampling_preset`'s and the evaluation's default there.

In chunks of at most this many passes the shipped model's activations stay in a core's cache (`docs/benchmarks.md`);
a model of EDGE's sizes is compute-bound and indifferent to the chunk."""

__all__ = [
    "CPU_MODEL_CALL_SEGMENTS",
    "NULL_CLASS",
    "default_max_batch_size",
    "edge_sampling_preset",
    "keep_mask_from_condition",
    "make_model_fn",
    "null_condition",
    "sample_classes",
]

NULL_CLASS = -1
"""The class id that marks an unconditional item in a class-conditioned ``model_fn`` call."""


def null_condition(model: DanceDecoder, frames: int | None = None) -> torch.Tensor:
    """The unconditional marker for `model`: ``tensor(NULL_CLASS)``, or an all-NaN (frames, C) window.

    Args:
        model: the denoiser.
        frames: window length of a feature-conditioned model (default its `seq_len`); unused for classes.
    """
    if model.is_class_conditional:
        return torch.tensor(NULL_CLASS)
    frames = model.config.seq_len if frames is None else frames
    return torch.full((frames, model.config.cond_feature_dim), float("nan"))


def keep_mask_from_condition(cond: torch.Tensor, class_conditional: bool) -> torch.Tensor:
    """Which items of a stacked condition are conditional: (N,) bool, False where the null marker is.

    Args:
        cond: (N,) class ids, or (N, L, C) feature windows.
        class_conditional: whether `cond` holds class ids.
    """
    if cond.dim() == 0:
        raise ValueError("`cond` must be stacked along dim 0 (one entry per item), got a scalar")
    if class_conditional:
        return cond != NULL_CLASS
    missing = torch.isnan(cond).flatten(1)
    keep = ~missing.all(dim=1)
    partial = keep & missing.any(dim=1)
    if partial.any():
        index = int(partial.nonzero()[0])
        raise ValueError(
            f"`cond` item {index} is partly NaN: a feature window must be finite, or all NaN to mark the null"
        )
    return keep


def make_model_fn(model: DanceDecoder, dtype: torch.dtype | None = None
                  ) -> Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]:
    """Wrap `model` as the core's ``model_fn(x, t, cond) -> x0`` (prediction_type ``"sample"``).

    Null markers in `cond` (see the module docstring) select EDGE's learned null per item, so one call
    holds the unconditional, source and target segments. The model must be in eval mode; it may be wrapped by a
    module that forwards its call (``torch.compile(model)``, `dpa_edge.model.compile.compile_model`). `dtype`: autocast
    each call to it (`dpa_edge.model.compile.resolve_dtype`; None: the model's own precision), its x0 returned in x's.
    """
    inner = check_motion_model(model)

    def model_fn(x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        if inner.training:
            raise RuntimeError("the model is in training mode (dropout on): call model.eval() before sampling")
        keep = keep_mask_from_condition(cond, model.is_class_conditional)
        if dtype is None:
            return model(x.to(model.dtype), t, cond, keep_mask=keep.to(x.device))
        with autocast(x.device, dtype):
            return model(x.to(model.dtype), t, cond, keep_mask=keep.to(x.device)).to(x.dtype)

    return model_fn


def default_max_batch_size(model: DanceDecoder) -> int | None:
    """Segment passes per model call for `model`'s device: `CPU_MODEL_CALL_SEGMENTS` on a CPU, no limit elsewhere."""
    return CPU_MODEL_CALL_SEGMENTS if model.device.type == "cpu" else None


def edge_sampling_preset(
    model: DanceDecoder,
    segment_length: int | None = None,
    max_batch_size: int | None = None,
    root_channels: Sequence[int] = ROOT_CHANNELS,
    stitching: str = DEFAULT_STITCHING,
    normalizer: MinMaxNormalizer | None = None,
    dtype: torch.dtype | None = None,
) -> SamplingPreset:
    """The core's EDGE preset (50 DDIM steps, eta 1, overlap L/2, ``"edge_ramp"``) driving `model`.

    Args:
        model: the denoiser, in eval mode.
        segment_length: frames per segment (default the model's `seq_len`).
        max_batch_size: split each model call into chunks of at most this many segments (None: the default for
            the model's device, `default_max_batch_size`).
        root_channels: root position channels for the overlap cost's alignment; ignored when `normalizer` is
            given (then `dpa_edge.model.representation.sampler_root_channels(normalizer)`: none for a root-velocity
            model).
        stitching: the preset's advice for the guidance's stitching (`DEFAULT_STITCHING`; ``"copy"``: EDGE's).
        normalizer: the model's normaliser; with it the sampler projects every x0 estimate's 6D rotations onto
            proper rotations (`dpa_edge.model.representation.rotation_projection`), as `dpa-motion` does. None: EDGE's
            sampler as it is.
        dtype: autocast the model's calls to it (`make_model_fn`; None: the model's float32).
    """
    length = model.config.seq_len if segment_length is None else segment_length
    if not 1 <= length <= model.config.seq_len:
        raise ValueError(f"`segment_length` must be in [1, {model.config.seq_len}] (the model's seq_len), got {length}")
    model_fn = make_model_fn(model, dtype)
    if normalizer is not None:
        root_channels = sampler_root_channels(normalizer)
    if max_batch_size is None:
        max_batch_size = default_max_batch_size(model)
    preset = edge_preset(model_fn, segment_length=length, root_channels=tuple(root_channels),
                         max_batch_size=max_batch_size, stitching=stitching)
    if normalizer is not None:
        preset.sampler.denoised_fn = rotation_projection(normalizer)
    return preset


@torch.no_grad()
def sample_classes(
    model: DanceDecoder,
    class_ids: torch.Tensor,
    num_inference_steps: int = 50,
    guidance_scale: float = 2.0,
    eta: float = 1.0,
    frames: int | None = None,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Single-class windows (no transition) by EDGE's DDIM with classifier-free guidance.

    ``x0 = unc + guidance_scale * (cond - unc)`` from one batched call per step (EDGE's ``guided_forward``),
    stepped by `edge_scheduler` (x0 clamped to [-1, 1], eps re-derived from it).

    Args:
        model: a class-conditioned `DanceDecoder` in eval mode.
        class_ids: (B,) class id of each window.
        num_inference_steps: DDIM steps (EDGE: 50).
        guidance_scale: the CFG weight w (EDGE: 2; 1 is plain conditional sampling).
        eta: DDIM noise (EDGE: 1).
        frames: window length (default the model's `seq_len`).
        generator: seeds the initial and per-step noise (a CPU generator).

    Returns:
        (B, frames, nfeats) normalised features.
    """
    if not model.is_class_conditional:
        raise ValueError("`model` must be class-conditioned (num_classes set), got a feature-conditioned model")
    frames = model.config.seq_len if frames is None else frames
    ids = class_ids.long().to(model.device)
    model_fn = make_model_fn(model)
    scheduler = edge_scheduler()
    scheduler.set_timesteps(num_inference_steps)
    shape = (ids.shape[0], frames, model.config.nfeats)
    x = torch.randn(shape, generator=generator).to(model.device, model.dtype)
    null = torch.full_like(ids, NULL_CLASS)
    for t in scheduler.timesteps:
        both = model_fn(torch.cat((x, x)), t.expand(2 * ids.shape[0]).to(model.device), torch.cat((ids, null)))
        conditional, unconditional = both.chunk(2)
        x0 = unconditional + guidance_scale * (conditional - unconditional)
        noise = torch.randn(shape, generator=generator).to(x)
        x = guarded_step(scheduler, x0, t, x, eta=eta, use_clipped_model_output=True, variance_noise=noise).prev_sample
    return x
