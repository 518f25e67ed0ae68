"""An analytic class-conditional denoiser for tests and examples: no training, exact posterior means.

Class ``c`` draws sequences ``x0 ~ N(mu_c, S)`` of shape (L, D) with ``S = C (x) I_D``, where the
temporal covariance ``C_ij = variance * exp(-|i - j| / length_scale)`` correlates frames. Under
``x_t = alpha x0 + sigma eps`` the conditional posterior mean is

    E[x0 | x_t, c] = mu_c + alpha C (alpha^2 C + sigma^2 I)^-1 (x_t - alpha mu_c),

and the unconditional one mixes these with the class responsibilities ``p(c | x_t)``. The model is
called like any ``model_fn(x, t, cond)``; ``cond`` holds class ids, ``NULL_CLASS`` (-1) = unconditional.
"""

from __future__ import annotations

import torch

from .conversions import NoiseLevel, check_prediction_type

NULL_CLASS = -1


class GaussianClassModel:
    """Exact denoiser of a mixture of temporally correlated Gaussian classes.

    Args:
        means: class means, (C, D) constant over time or (C, L, D).
        segment_length: L.
        variance, length_scale: the temporal covariance ``variance * exp(-|i-j| / length_scale)``.
        prediction_type: what the call returns (one of ``PREDICTION_TYPES``).
        alphas_cumprod: (T,) table mapping integer timesteps to ``alpha_bar`` (diffusion schedulers).
        num_train_timesteps: flow matching maps timestep t to ``sigma = t / num_train_timesteps``.
        class_probs: prior class probabilities of the unconditional model (default uniform).
    """

    def __init__(self, means: torch.Tensor, segment_length: int, variance: float = 0.05, length_scale: float = 4.0,
                 prediction_type: str = "sample", alphas_cumprod: torch.Tensor | None = None,
                 num_train_timesteps: int = 1000, class_probs: torch.Tensor | None = None) -> None:
        self.prediction_type = check_prediction_type(prediction_type)
        means = torch.as_tensor(means, dtype=torch.float64)
        if means.dim() == 2:
            means = means[:, None, :].expand(-1, segment_length, -1)
        if means.dim() != 3 or means.shape[1] != segment_length:
            raise ValueError(f"`means` must be (C, D) or (C, {segment_length}, D), got {tuple(means.shape)}.")
        if prediction_type != "flow" and alphas_cumprod is None:
            raise ValueError(f"`alphas_cumprod` is required for prediction_type={prediction_type!r}.")
        if variance <= 0 or length_scale <= 0:
            raise ValueError("`variance` and `length_scale` must be > 0.")
        self.means = means.clone()
        self.num_classes, self.segment_length, self.num_channels = means.shape
        idx = torch.arange(segment_length, dtype=torch.float64)
        self.covariance = variance * torch.exp(-(idx[:, None] - idx[None, :]).abs() / length_scale)
        self._eigval, self._eigvec = torch.linalg.eigh(self.covariance)
        self.alphas_cumprod = None if alphas_cumprod is None else torch.as_tensor(alphas_cumprod, dtype=torch.float64)
        self.num_train_timesteps = num_train_timesteps
        probs = torch.full((self.num_classes,), 1.0 / self.num_classes) if class_probs is None else class_probs
        self.log_prior = torch.as_tensor(probs, dtype=torch.float64).log()

    def noise_level(self, t: torch.Tensor) -> NoiseLevel:
        """``(alpha, sigma)`` of timesteps t (N,)."""
        if self.prediction_type == "flow":
            return NoiseLevel.from_flow_sigma(t.detach().cpu().to(torch.float64) / self.num_train_timesteps)
        return NoiseLevel.from_alpha_bar(self.alphas_cumprod[t.detach().cpu().long()])

    def posterior_mean(self, x_t: torch.Tensor, level: NoiseLevel, cond: torch.Tensor) -> torch.Tensor:
        """E[x0 | x_t, c] for class ids ``cond`` (N,), the unconditional mean where ``cond == NULL_CLASS``."""
        x = x_t.detach().cpu().to(torch.float64)
        a, s = level.alpha.reshape(-1, 1, 1, 1), level.sigma.reshape(-1, 1, 1, 1)  # (N, 1, 1, 1)
        lam = self._eigval.reshape(1, 1, -1, 1)
        resid = x[:, None] - a * self.means[None]  # (N, C, L, D)
        spectral = torch.einsum("lm,nclD->ncmD", self._eigvec, resid)  # V^T resid
        gain = a * lam / (a * a * lam + s * s)
        x0_c = self.means[None] + torch.einsum("lm,ncmD->nclD", self._eigvec, gain * spectral)
        log_lik = -0.5 * (spectral.pow(2) / (a * a * lam + s * s)).sum((2, 3))  # (N, C), shared terms dropped
        resp = torch.softmax(self.log_prior[None] + log_lik, dim=-1)
        cond = cond.detach().cpu().long().reshape(-1)
        if ((cond < NULL_CLASS) | (cond >= self.num_classes)).any():
            raise ValueError(f"class ids must be in [0, {self.num_classes}) or {NULL_CLASS}, got {cond.tolist()}.")
        onehot = torch.zeros_like(resp)
        known = cond >= 0
        onehot[known, cond[known]] = 1.0
        weights = torch.where(known[:, None], onehot, resp)
        return torch.einsum("nc,ncld->nld", weights, x0_c)

    def __call__(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """The native prediction for noisy segments x (N, L, D) at timesteps t (N,)."""
        if x.shape[1:] != (self.segment_length, self.num_channels):
            raise ValueError(f"x must be (N, {self.segment_length}, {self.num_channels}), got {tuple(x.shape)}.")
        level = self.noise_level(t)
        x0 = self.posterior_mean(x, level, cond)
        xd = x.detach().cpu().to(torch.float64)
        a, s = level.alpha.reshape(-1, 1, 1), level.sigma.reshape(-1, 1, 1)
        eps = (xd - a * x0) / s
        if self.prediction_type == "sample":
            out = x0
        elif self.prediction_type == "epsilon":
            out = eps
        elif self.prediction_type == "v_prediction":
            out = a * eps - s * x0
        else:  # flow velocity
            out = eps - x0
        return out.to(device=x.device, dtype=x.dtype)

    def sample(self, cls: int, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Draw n exact samples (n, L, D) of class ``cls``."""
        chol = torch.linalg.cholesky(self.covariance)
        z = torch.randn((n, self.segment_length, self.num_channels), generator=generator, dtype=torch.float64)
        return self.means[cls][None] + torch.einsum("lm,nmd->nld", chol, z)
