"""A noise-conditioned motion critic: whether an x0 estimate comes from real motion or from the model's own.

Discriminator guidance (Kim et al. 2023) trains a discriminator between real and generated samples and adds its
log density ratio's gradient to the score. Here the critic reads what M-DPA's objective sees, the x0 estimate at
noise level t, in the model's (normalised) feature space, so its gradient is the one the core's
:func:`dpa_guidance.critic.critic_linear_term` needs. Its examples are made by the model itself:

1. real windows of the **training split only** (never the held-out split that the evaluation scores against), and
   as many of the model's own class-guided samples (`sample_classes`, the training split's class mix, seeds from
   `CRITIC_SEED_OFFSET`, disjoint from every evaluation seed);
2. each noised to a timestep drawn uniformly from the training schedule and denoised once by the model with
   classifier-free guidance at the window's class (scale 2, the evaluation's), unclipped as the objective sees it;
3. a small temporal conv net with a FiLM time embedding learns ``logit = log D / (1 - D)`` by logistic loss, which
   at the optimum of a balanced problem is the log density ratio ``log p_real(x0 | t) / p_model(x0 | t)``.

The clips of a held-back tenth of the training windows validate it (accuracy, by clip so that overlapping
windows do not leak). A critic records the model it was made for (its weights' SHA-256), its data and seeds.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from pathlib import Path

import torch
from diffusers import ConfigMixin, ModelMixin
from diffusers.configuration_utils import register_to_config
from torch import nn

from dpa_edge.data.windows import WindowSet
from dpa_edge.generation.sampler import NULL_CLASS, make_model_fn, sample_classes
from dpa_edge.model.network import DanceDecoder, cosine_alphas_cumprod
from dpa_edge.model.representation import MinMaxNormalizer, motion_to_features

__all__ = ["CRITIC_SEED_OFFSET", "MotionCritic", "critic_examples", "model_sha256", "train_critic"]

CRITIC_SEED_OFFSET = 30_000_000
"""Seeds of the critic's own samples: ``CRITIC_SEED_OFFSET + chunk``, disjoint from the evaluation's seeds."""

GUIDANCE_SCALE = 2.0
KERNEL_SIZE = 5


def model_sha256(directory: str | Path) -> str:
    """SHA-256 of a model folder's weights file, the identity a critic records."""
    path = Path(directory) / "diffusion_pytorch_model.safetensors"
    return hashlib.sha256(path.read_bytes()).hexdigest()


class MotionCritic(ModelMixin, ConfigMixin):
    """Logit of "real" for x0 estimates (N, L, F) at timesteps (N,): a temporal conv net, FiLM on the time.

    Args:
        nfeats: features per frame F (the model's).
        window: frames L of the windows it was trained on.
        hidden: conv channels.
        num_train_timesteps: the diffusion schedule's length (timesteps are embedded as ``t / num_train_timesteps``).
        model_sha256: the weights' SHA-256 of the model whose samples it knows.
        classes: the model's class names.
    """

    @register_to_config
    def __init__(self, nfeats: int, window: int, hidden: int = 96, num_train_timesteps: int = 1000,
                 model_sha256: str = "", classes: Sequence[str] = ()) -> None:
        super().__init__()
        pad = KERNEL_SIZE // 2
        self.inp = nn.Conv1d(nfeats, hidden, KERNEL_SIZE, padding=pad)
        self.time = nn.Sequential(nn.Linear(32, hidden), nn.SiLU(), nn.Linear(hidden, 2 * hidden))
        self.body = nn.Sequential(
            nn.SiLU(), nn.Conv1d(hidden, hidden, KERNEL_SIZE, padding=2 * pad, dilation=2),
            nn.SiLU(), nn.Conv1d(hidden, hidden, KERNEL_SIZE, padding=4 * pad, dilation=4), nn.SiLU(),
        )
        self.head = nn.Linear(2 * hidden, 1)

    def _time_embedding(self, t: torch.Tensor) -> torch.Tensor:
        u = t.to(self.head.weight.dtype)[:, None] / self.config.num_train_timesteps
        freqs = torch.exp(torch.arange(16, device=t.device, dtype=u.dtype) * (math.log(1000.0) / 15))
        return torch.cat([(u * freqs).sin(), (u * freqs).cos()], dim=-1)

    def forward(self, x0: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """(N,) logits, the critic's log density ratio, of x0 (N, L, F) at timesteps t (N,)."""
        if x0.dim() != 3 or x0.shape[-1] != self.config.nfeats:
            raise ValueError(f"the critic reads (N, frames, {self.config.nfeats}) x0 estimates, got {tuple(x0.shape)}")
        scale, shift = self.time(self._time_embedding(t.reshape(-1).expand(x0.shape[0])))[:, :, None].chunk(2, 1)
        hidden = self.body(self.inp(x0.transpose(1, 2)) * (1 + scale) + shift)
        return self.head(torch.cat([hidden.mean(-1), hidden.amax(-1)], dim=-1))[:, 0]


def _normalised_windows(windows: WindowSet, normalizer: MinMaxNormalizer) -> torch.Tensor:
    return normalizer.normalize(motion_to_features(windows.local_rotations, windows.root_positions)).float()


@torch.no_grad()
def _denoised(model: DanceDecoder, x0: torch.Tensor, labels: torch.Tensor, generator: torch.Generator,
              batch_size: int = 256) -> tuple[torch.Tensor, torch.Tensor]:
    """Each window noised to a uniform timestep and denoised once with CFG at its class: (x0_hat, t)."""
    alphas = cosine_alphas_cumprod(model.config.get("num_train_timesteps", 1000))
    t = torch.randint(0, len(alphas), (x0.shape[0],), generator=generator)
    noise = torch.randn(x0.shape, generator=generator)
    a = alphas[t].sqrt()[:, None, None]
    x_t = a * x0 + (1 - a**2).sqrt() * noise
    model_fn = make_model_fn(model)
    out = []
    for part in torch.arange(x0.shape[0]).split(batch_size):
        n = len(part)
        both = model_fn(torch.cat([x_t[part], x_t[part]]), torch.cat([t[part], t[part]]),
                        torch.cat([labels[part], torch.full((n,), NULL_CLASS)]))
        conditional, unconditional = both.chunk(2)
        out.append(unconditional + GUIDANCE_SCALE * (conditional - unconditional))
    return torch.cat(out), t


def critic_examples(model: DanceDecoder, normalizer: MinMaxNormalizer, windows: WindowSet, *, seed: int = 0,
                    num_inference_steps: int = 50, chunk: int = 512) -> dict[str, torch.Tensor]:
    """The critic's examples: ``x0`` (2N, L, F) estimates, ``t`` (2N,), ``real`` (2N,) bool, ``group`` (2N,).

    N real training windows and N of the model's own samples with the same labels; ``group`` numbers the real
    windows' clips (a generated window is its own group), for a validation split by clip.
    """
    model.eval()
    real = _normalised_windows(windows, normalizer)
    fakes = []
    for i, part in enumerate(windows.labels.split(chunk)):
        generator = torch.Generator().manual_seed(CRITIC_SEED_OFFSET + seed * 1000 + i)
        fakes.append(sample_classes(model, part, num_inference_steps=num_inference_steps,
                                    frames=real.shape[1], generator=generator).float())
    x0 = torch.cat([real, torch.cat(fakes)])
    labels = torch.cat([windows.labels, windows.labels])
    x0_hat, t = _denoised(model, x0, labels, torch.Generator().manual_seed(CRITIC_SEED_OFFSET + seed * 1000 + 999))
    clips = {name: i for i, name in enumerate(dict.fromkeys(windows.clip_names))}
    group = torch.tensor([clips[name] for name in windows.clip_names] + list(range(len(clips), len(clips) + len(real))))
    return {"x0": x0_hat, "t": t, "real": torch.arange(len(x0)) < len(real), "group": group}


def train_critic(examples: dict[str, torch.Tensor], *, nfeats: int, model_sha: str = "", classes: Sequence[str] = (),
                 epochs: int = 12, batch_size: int = 256, lr: float = 2e-3, hidden: int = 96,
                 validation: float = 0.1, seed: int = 0) -> tuple[MotionCritic, dict]:
    """Fit a `MotionCritic` on `critic_examples`; returns it (eval mode) and its validation record."""
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    is_val = torch.zeros(len(examples["real"]), dtype=torch.bool)
    for kind in (True, False):  # a tenth of the real clips and a tenth of the samples
        groups = examples["group"][examples["real"] == kind].unique()
        held = groups[torch.randperm(len(groups), generator=generator)[: max(1, round(validation * len(groups)))]]
        is_val |= torch.isin(examples["group"], held) & (examples["real"] == kind)
    train = (~is_val).nonzero().flatten()
    critic = MotionCritic(nfeats=nfeats, window=examples["x0"].shape[1], hidden=hidden, model_sha256=model_sha,
                          classes=tuple(classes))
    optimizer = torch.optim.AdamW(critic.parameters(), lr=lr, weight_decay=1e-2)
    steps = epochs * math.ceil(len(train) / batch_size)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=steps)
    target = examples["real"].float()
    critic.train()
    for _ in range(epochs):
        for batch in train[torch.randperm(len(train), generator=generator)].split(batch_size):
            loss = nn.functional.binary_cross_entropy_with_logits(
                critic(examples["x0"][batch], examples["t"][batch]), target[batch])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
    critic.eval()
    with torch.no_grad():
        logits = critic(examples["x0"][is_val], examples["t"][is_val])
    real = examples["real"][is_val]
    balanced = 0.5 * (float((logits[real] > 0).float().mean()) + float((logits[~real] <= 0).float().mean()))
    record = {"validation_balanced_accuracy": balanced, "validation_examples": int(is_val.sum()),
              "train_examples": int(len(train)), "epochs": epochs, "seed": seed}
    return critic, record
