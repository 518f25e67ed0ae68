"""The recipe a model folder records (``training.json``): `TrainConfig`, and the named presets `PRESETS`.

Inference reads it back with the model (`dpa_edge.model.pretrained`); training (`dpa_edge.training.train`) runs it.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from dpa_edge.checks import check_choice, from_fields

__all__ = ["DATASETS", "MIXED_PRECISION", "OPTIMIZERS", "PRESETS", "TrainConfig", "preset", "steps_per_epoch"]

OPTIMIZERS = ("adan", "adamw")
DATASETS = ("embedded", "aist_amass")
MIXED_PRECISION = ("auto", "no", "fp16", "bf16")


def _check_int(name: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"`{name}` must be an integer >= {minimum}, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """Everything that defines a training run; `PRESETS` holds the paper's and the shipped default's.

    Attributes:
        num_layers, latent_dim, num_heads, ff_size, dropout: the `DanceDecoder` sizes.
        dataset: one of `DATASETS`: the embedded set, or AIST++ genres + one AMASS class (folders at run time:
            `train`'s `aist_dir`, `amass_dir`, `humanml3d_index`; any subset of the genres).
        window, stride: frames per training window and between window starts (30 fps).
        num_classes: style classes; ``None`` takes them from the data (the paper preset: whichever genres the
            AIST++ folder holds, plus AMASS's ``everyday``), a number must match it.
        mirror: add the left/right mirror image of every training window.
        heading_copies: add this many copies of every window turned by a random heading (seeded).
        batch_size: windows per optimizer step, over all processes.
        class_balance: draw every batch with replacement so that each class is equally likely (the
            embedded set is 72 % everyday; it also makes the unconditional model a class-uniform mixture
            instead of mostly the source class); off: epoch-wise permutations of the windows.
        root_velocity: encode the horizontal root as per-frame velocity (translation-free windows,
            `MinMaxNormalizer.root_velocity`); off: EDGE's absolute root positions.
        precondition: EDM preconditioning of the x0 network (`DanceDecoder`'s `sigma_data`, set to the
            std of the normalised training windows); off (default): EDGE's raw x0 output (the model card says
            why the shipped default is trained without it).
        learning_rate, weight_decay: of the optimizer (EDGE: 4e-4, 0.02).
        optimizer: one of `OPTIMIZERS`.
        adan_betas: Adan's three betas (EDGE: 0.02, 0.08, 0.01); AdamW uses torch's defaults.
        max_grad_norm: gradient clipping norm (0 disables).
        ema_decay: EMA decay of the weights (EDGE: 0.9999).
        ema_warmup: use ``min(ema_decay, (1 + s) / (10 + s))`` at step s, so early weights fade quickly.
        cond_drop_prob: probability that an item trains the unconditional (null) output (EDGE: 0.25).
        num_train_timesteps: diffusion steps of the cosine schedule (EDGE: 1000).
        epochs: passes over the training windows; ignored when `max_steps` is set.
        max_steps: optimizer steps of the run.
        checkpoint_every: steps between checkpoints (the last step always gets one).
        log_every: steps averaged into one entry of the loss history.
        mixed_precision: one of `MIXED_PRECISION`: ``"no"``; ``"bf16"`` (autocast on a CPU or a GPU);
            ``"fp16"`` (a GPU only, with loss scaling); ``"auto"``: bf16 (or fp16) on a GPU, off on a CPU.
        seed: seeds the weights, the augmentation, the data order and every step's randomness.
    """

    num_layers: int = 4
    latent_dim: int = 128
    num_heads: int = 4
    ff_size: int = 256
    dropout: float = 0.0
    dataset: str = "embedded"
    window: int = 30
    stride: int = 5
    num_classes: int | None = None
    mirror: bool = False
    heading_copies: int = 0
    batch_size: int = 64
    class_balance: bool = True
    root_velocity: bool = True
    precondition: bool = False
    learning_rate: float = 4e-4
    weight_decay: float = 0.02
    optimizer: str = "adan"
    adan_betas: tuple[float, float, float] = (0.02, 0.08, 0.01)
    max_grad_norm: float = 1.0
    ema_decay: float = 0.999
    ema_warmup: bool = True
    cond_drop_prob: float = 0.25
    num_train_timesteps: int = 1000
    epochs: int | None = None
    max_steps: int | None = 6953
    checkpoint_every: int = 250
    log_every: int = 10
    mixed_precision: str = "auto"
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "adan_betas", tuple(float(b) for b in self.adan_betas))
        for name in ("num_layers", "latent_dim", "num_heads", "ff_size", "window", "stride", "batch_size",
                     "num_train_timesteps", "checkpoint_every", "log_every"):
            _check_int(name, getattr(self, name), minimum=1)
        _check_int("heading_copies", self.heading_copies, minimum=0)
        for name in ("num_classes", "epochs", "max_steps"):
            if getattr(self, name) is not None:
                _check_int(name, getattr(self, name), minimum=1)
        if self.epochs is None and self.max_steps is None:
            raise ValueError("one of `epochs` and `max_steps` must be set, got both None")
        check_choice("dataset", self.dataset, list(DATASETS))
        check_choice("optimizer", self.optimizer, list(OPTIMIZERS))
        check_choice("mixed_precision", self.mixed_precision, list(MIXED_PRECISION))
        for name in ("dropout", "cond_drop_prob", "ema_decay"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"`{name}` must be in [0, 1), got {getattr(self, name)!r}")
        if len(self.adan_betas) != 3 or not all(0.0 < b <= 1.0 for b in self.adan_betas):
            raise ValueError(f"`adan_betas` must be three numbers in (0, 1], got {self.adan_betas!r}")
        if self.learning_rate <= 0 or self.weight_decay < 0 or self.max_grad_norm < 0:
            raise ValueError(
                "`learning_rate` must be > 0 and `weight_decay`, `max_grad_norm` >= 0, got "
                f"{self.learning_rate!r}, {self.weight_decay!r}, {self.max_grad_norm!r}"
            )

    def to_dict(self) -> dict[str, Any]:
        """The config as plain JSON-able values."""
        data = asdict(self)
        data["adan_betas"] = list(self.adan_betas)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Build a config from `to_dict`'s output; unknown keys are refused with the valid ones."""
        return from_fields(cls, data)

    def to_json(self, path: str | Path) -> Path:
        """Write the config to a JSON file."""
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    @classmethod
    def from_json(cls, path: str | Path) -> TrainConfig:
        """Read a config written by `to_json`."""
        return cls.from_dict(json.loads(Path(path).read_text()))

    def model_kwargs(self, nfeats: int, num_classes: int, sigma_data: float | None = None) -> dict[str, Any]:
        """The `DanceDecoder` arguments of this config for data with `nfeats` features.

        `sigma_data` (the normalised data's std) is required when `precondition` is on.
        """
        if self.precondition and sigma_data is None:
            raise ValueError("`precondition` needs `sigma_data`, the std of the normalised training windows")
        return {
            "nfeats": nfeats, "seq_len": self.window, "latent_dim": self.latent_dim, "ff_size": self.ff_size,
            "num_layers": self.num_layers, "num_heads": self.num_heads, "dropout": self.dropout,
            "cond_feature_dim": None, "num_classes": num_classes,
            "sigma_data": round(float(sigma_data), 6) if self.precondition else None,
            "num_train_timesteps": self.num_train_timesteps,
        }

    def total_steps(self, num_windows: int) -> int:
        """Optimizer steps of the run: `max_steps`, else `epochs` full batches per epoch."""
        if self.max_steps is not None:
            return self.max_steps
        return self.epochs * steps_per_epoch(num_windows, self.batch_size)


PRESETS: dict[str, TrainConfig] = {
    # The paper's sizes (Sec. 4) with EDGE's optimizer settings (the paper's learning rate was lost). Its classes
    # come from the data: the paper's 10 AIST++ genres + AMASS make 11, any subset of the genres works.
    "paper": TrainConfig(
        num_layers=8, latent_dim=512, num_heads=8, ff_size=1024, dropout=0.1, dataset="aist_amass",
        window=150, stride=15, num_classes=None, mirror=False, batch_size=512, learning_rate=4e-4,
        weight_decay=0.02, ema_decay=0.9999, ema_warmup=False, epochs=2000, max_steps=None,
        checkpoint_every=1000, log_every=50, class_balance=False, root_velocity=False, precondition=False,
    ),
    # Small enough to train on a 2-core CPU in under an hour on the embedded set (MODEL_CARD.md says why).
    "default": TrainConfig(),
}


def preset(name: str) -> TrainConfig:
    """The named preset config (`PRESETS`)."""
    return PRESETS[check_choice("config", name, sorted(PRESETS))]


def steps_per_epoch(num_windows: int, batch_size: int) -> int:
    """Full batches per pass over the data (the last partial batch is dropped, at least one batch)."""
    return max(num_windows // batch_size, 1)
