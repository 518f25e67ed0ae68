"""Guiding away from a weaker model (autoguidance, Karras et al. 2024), as a ``model_fn`` that wraps two.

``autoguided(model_fn, weak_model_fn, scale)`` returns the denoiser ``D + scale * (D - D_weak)`` on the same
inputs: every row of the sampler's call (unconditional, source and target) is extrapolated away from the weak
model's prediction under the same condition. The guidance's mix is affine with coefficients that sum to one
(``(1 - s) U + s (1 - w) A + s w B``), so the mixed prediction is then exactly ``P(w) + scale * (P(w) - P_weak(w))``:
the guided prediction extrapolated away from the weak model's under the same mixed condition, for every schedule
and for M-DPA alike. M-DPA's control energy is then measured against the autoguided unconditional prediction
``U + scale * (U - U_weak)``: the weak model's correction applies whatever the weights, so it belongs to the
uncontrolled dynamics, and the control is the class guidance alone (docs/method.md).

The weak model is the model's own kind (the same data, classes, representation and prediction type), smaller
or less trained; with the weak model equal to the model nothing changes, at any scale. ``interval`` limits the
extrapolation to the timesteps ``lo <= t <= hi`` (elsewhere the weak model is not called).
"""

from __future__ import annotations

import math

import torch

from .sampling import ModelFn, _as_prediction


def autoguided(model_fn: ModelFn, weak_model_fn: ModelFn, scale: float,
               interval: tuple[float, float] | None = None) -> ModelFn:
    """The ``model_fn`` ``D + scale * (D - D_weak)``, or ``D`` itself at timesteps outside ``interval``."""
    if not (math.isfinite(float(scale)) and float(scale) >= 0):
        raise ValueError(f"`scale` of the weak-model guidance must be a finite number >= 0, got {scale}.")
    if interval is not None and not (len(interval) == 2 and float(interval[0]) <= float(interval[1])):
        raise ValueError(f"`interval` must be (lo, hi) timesteps with lo <= hi, or None, got {interval}.")
    scale = float(scale)

    def guided(x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        strong = _as_prediction(model_fn(x, t, cond))
        if scale == 0 or (interval is not None and not interval[0] <= float(t.reshape(-1)[0]) <= interval[1]):
            return strong
        weak = _as_prediction(weak_model_fn(x, t, cond))
        if weak.shape != strong.shape:
            raise ValueError(f"`weak_model_fn` returned {tuple(weak.shape)} where the model returns "
                             f"{tuple(strong.shape)}: the weak model must be of the model's own kind.")
        return strong + scale * (strong - weak.to(strong.dtype))

    return guided

