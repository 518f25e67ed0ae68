"""Affine maps between a model's native prediction and its eps / x0 estimates.

Every supported forward process writes the noisy state as ``x_t = alpha * x0 + sigma * eps``:

- diffusion (DDPM/DDIM family): ``alpha = sqrt(alpha_bar)``, ``sigma = sqrt(1 - alpha_bar)``;
- flow matching (rectified flow): ``alpha = 1 - s``, ``sigma = s`` for the flow time ``s``.

Given ``x_t``, each native output (``"epsilon"``, ``"sample"`` = x0, ``"v_prediction"`` =
``alpha * eps - sigma * x0``, ``"flow"`` = ``eps - x0``) maps affinely to eps and to x0, so mixing
predictions is the same operation in every space. Coefficients are returned as ``(scale, offset)``
with ``estimate = scale * prediction + offset``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

PREDICTION_TYPES = ("epsilon", "sample", "v_prediction", "flow")


def check_prediction_type(prediction_type: str) -> str:
    """Return ``prediction_type`` or raise a ValueError listing the supported ones."""
    if prediction_type not in PREDICTION_TYPES:
        raise ValueError(f"`prediction_type` must be one of {PREDICTION_TYPES}, got {prediction_type!r}.")
    return prediction_type


@dataclass(frozen=True)
class NoiseLevel:
    """Coefficients of ``x_t = alpha * x0 + sigma * eps`` at one step; tensors broadcast over the batch."""

    alpha: torch.Tensor
    sigma: torch.Tensor

    @classmethod
    def from_alpha_bar(cls, alpha_bar: torch.Tensor | float) -> NoiseLevel:
        """Diffusion: ``alpha = sqrt(alpha_bar)``, ``sigma = sqrt(1 - alpha_bar)``."""
        alpha_bar = torch.as_tensor(alpha_bar, dtype=torch.float64)
        if not torch.all((alpha_bar > 0) & (alpha_bar <= 1)):
            raise ValueError(f"`alpha_bar` must lie in (0, 1], got {alpha_bar.tolist()}.")
        return cls(alpha=alpha_bar.sqrt(), sigma=(1 - alpha_bar).clamp_min(0).sqrt())

    @classmethod
    def from_flow_sigma(cls, sigma: torch.Tensor | float) -> NoiseLevel:
        """Flow matching: ``x_t = (1 - sigma) x0 + sigma eps``."""
        sigma = torch.as_tensor(sigma, dtype=torch.float64)
        if not torch.all((sigma >= 0) & (sigma <= 1)):
            raise ValueError(f"flow `sigma` must lie in [0, 1], got {sigma.tolist()}.")
        return cls(alpha=1 - sigma, sigma=sigma)


def eps_coefficients(prediction_type: str, level: NoiseLevel, x_t: torch.Tensor):
    """``(scale, offset)`` with ``eps = scale * prediction + offset``; scale is (B,), offset like x_t."""
    a, s = level.alpha, level.sigma
    if prediction_type == "epsilon":
        return torch.ones_like(a), torch.zeros_like(x_t)
    if prediction_type == "sample":  # eps = (x - a x0) / s
        return -a / s, _bcast(1 / s, x_t) * x_t
    if prediction_type == "v_prediction":  # eps = a v + s x
        return a, _bcast(s, x_t) * x_t
    if prediction_type == "flow":  # eps = x + (1 - s) v
        return a, x_t
    raise ValueError(f"`prediction_type` must be one of {PREDICTION_TYPES}, got {prediction_type!r}.")


def x0_coefficients(prediction_type: str, level: NoiseLevel, x_t: torch.Tensor):
    """``(scale, offset)`` with ``x0 = scale * prediction + offset`` (Tweedie's estimate for eps models)."""
    a, s = level.alpha, level.sigma
    if prediction_type == "epsilon":  # x0 = (x - s eps) / a
        return -s / a, _bcast(1 / a, x_t) * x_t
    if prediction_type == "sample":
        return torch.ones_like(a), torch.zeros_like(x_t)
    if prediction_type == "v_prediction":  # x0 = a x - s v
        return -s, _bcast(a, x_t) * x_t
    if prediction_type == "flow":  # x0 = x - s v
        return -s, x_t
    raise ValueError(f"`prediction_type` must be one of {PREDICTION_TYPES}, got {prediction_type!r}.")


def to_eps(prediction: torch.Tensor, x_t: torch.Tensor, prediction_type: str, level: NoiseLevel):
    """Convert a native prediction to the eps estimate."""
    scale, offset = eps_coefficients(prediction_type, level, x_t)
    return _bcast(scale, prediction) * prediction + offset


def to_x0(prediction: torch.Tensor, x_t: torch.Tensor, prediction_type: str, level: NoiseLevel):
    """Convert a native prediction to the x0 estimate."""
    scale, offset = x0_coefficients(prediction_type, level, x_t)
    return _bcast(scale, prediction) * prediction + offset


def from_x0(x0: torch.Tensor, x_t: torch.Tensor, prediction_type: str, level: NoiseLevel):
    """The native prediction whose x0 estimate is ``x0`` at state ``x_t`` (inverse of :func:`to_x0`)."""
    scale, offset = x0_coefficients(prediction_type, level, x_t)
    return (x0 - offset) / _bcast(scale, x0)


def _bcast(coef: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """Reshape a scalar or (B,) coefficient to broadcast against ``like`` (B, ...), in its dtype."""
    coef = torch.as_tensor(coef, device=like.device).to(like.dtype)
    if coef.dim() == 0:
        return coef
    return coef.reshape(coef.shape + (1,) * (like.dim() - coef.dim()))
