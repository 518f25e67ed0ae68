"""EDGE's own long-form sampling as a preset of the core's sampler: its DDIM scheduler and settings."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from diffusers import DDIMScheduler

from dpa_guidance.sampling import LongRangeSampler, ModelFn
from dpa_guidance.schedules import register_guidance_scale
from dpa_guidance.stitching import DEFAULT_BLEND_WINDOW, DEFAULT_STITCHING


@dataclass(frozen=True)
class SamplingPreset:
    """A configured sampler plus the ``sample()`` settings, guidance scale and stitching that go with it."""

    sampler: LongRangeSampler
    num_inference_steps: int
    eta: float
    guidance_scale: float | str
    stitching: str = DEFAULT_STITCHING  # advice: the stitching to configure the guidance with (it alone decides)
    blend_window: str = DEFAULT_BLEND_WINDOW


EDGE_GUIDANCE_SCALE = 2.0
"""EDGE's ``guidance_weight``."""


def edge_ramp(step: int, num_steps: int) -> float:
    """EDGE's long-form guidance scale at step ``i`` of ``N``: ``min(s, 2 s i / (N - 1))`` with EDGE's ``s = 2``."""
    s = EDGE_GUIDANCE_SCALE
    return s if num_steps < 2 else min(s, 2 * s * step / (num_steps - 1))


register_guidance_scale("edge_ramp", edge_ramp)  # guiders name it ``guidance_scale="edge_ramp"``


def edge_scheduler() -> DDIMScheduler:
    """EDGE's DDIM: cosine betas, x0 clamped to [-1, 1], trailing spacing (its ``linspace(-1, 999)``)."""
    return DDIMScheduler(
        num_train_timesteps=1000, beta_schedule="squaredcos_cap_v2", clip_sample=True, set_alpha_to_one=True,
        timestep_spacing="trailing", prediction_type="sample",
    )


def edge_preset(model_fn: ModelFn, segment_length: int = 150, root_channels: Sequence[int] = (4, 5, 6),
                max_batch_size: int | None = None, stitching: str = DEFAULT_STITCHING,
                blend_window: str = DEFAULT_BLEND_WINDOW) -> SamplingPreset:
    """EDGE's long-form sampling (Tseng et al. 2023), with the predictions cross-faded on the overlaps.

    50 DDIM steps, eta 1, overlap L/2, eps re-derived from the clamped x0, guidance ``"edge_ramp"``;
    ``root_channels`` default to EDGE's feature layout ``[4 contacts | 3 root | 6D rotations]``.
    ``stitching="copy"`` is EDGE's own (each window's head overwritten by the previous tail): it jolts where a
    window's own frames resume; the default ``"crossfade"`` does not (`dpa_guidance.stitching`). Like the guidance
    scale, the stitching is the preset's advice for the guidance: ``ScheduleGuidance(..., stitching=preset.stitching)``.
    """
    sampler = LongRangeSampler(model_fn, edge_scheduler(), prediction_type="sample", segment_length=segment_length,
                               overlap=segment_length // 2, root_channels=root_channels,
                               max_batch_size=max_batch_size, use_clipped_model_output=True)
    return SamplingPreset(sampler=sampler, num_inference_steps=50, eta=1.0, guidance_scale="edge_ramp",
                          stitching=stitching, blend_window=blend_window)
