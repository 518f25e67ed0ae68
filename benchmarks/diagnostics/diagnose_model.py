"""Two quick diagnostics of a trained model (the ones that led to the root-velocity default, MODEL_CARD.md).

1. Low-noise denoising: mean squared x0 error on training windows of each class, noised to timestep t, against
   the noise variance ``1 - abar_t`` (what returning the noisy input would give, up to the 1/abar scale).
2. Jitter: mean joint acceleration (m/s^2, global and root-relative) of single-class samples (EDGE's DDIM,
   50 steps, CFG 2) against the held-out windows', with the held-out classifier's recall per class.

    python benchmarks/diagnostics/diagnose_model.py [--model DIR] [--per-class 12] [--seed 0]
"""

from __future__ import annotations

import argparse

import torch

from dpa_edge import edge_scheduler
from dpa_edge.data.windows import embedded_windows, feature_windows
from dpa_edge.evaluation.classifier import MotionClassifier
from dpa_edge.evaluation.instruments import DEFAULT_CLASSIFIER_DIR
from dpa_edge.generation.sampler import make_model_fn, sample_classes
from dpa_edge.model.pretrained import DEFAULT_MODEL_DIR, load_pretrained
from dpa_edge.model.representation import FPS, features_to_positions

CLASSIFIER = DEFAULT_CLASSIFIER_DIR


def acceleration(positions: torch.Tensor) -> tuple[float, float]:
    """Mean joint acceleration magnitude of (N, T, J, 3) positions: global and root-relative."""
    def mean_acc(p):
        return float(((p[:, 2:] - 2 * p[:, 1:-1] + p[:, :-2]) * FPS**2).norm(dim=-1).mean())
    return mean_acc(positions), mean_acc(positions - positions[:, :, :1])


@torch.no_grad()
def denoising_errors(model, normalizer, classes, per_class: int, seed: int, timesteps=(50, 200, 500)) -> None:
    """Print the x0 error per class at each timestep against the noise variance."""
    windows = embedded_windows("train")
    x0 = normalizer.normalize(feature_windows(windows).float())
    model_fn, alpha_bar = make_model_fn(model), edge_scheduler().alphas_cumprod
    generator = torch.Generator().manual_seed(seed)
    for t in timesteps:
        errors = []
        for c in range(len(classes)):
            index = (windows.labels == c).nonzero()[:, 0]
            x = x0[index[torch.randperm(len(index), generator=generator)[:per_class]]]
            x_t = alpha_bar[t].sqrt() * x + (1 - alpha_bar[t]).sqrt() * torch.randn(x.shape, generator=generator)
            prediction = model_fn(x_t, torch.full((len(x),), t), torch.full((len(x),), c))
            errors.append(f"{classes[c]} {float((prediction - x).square().mean()):.4f}")
        print(f"t={t}: noise variance {float(1 - alpha_bar[t]):.4f}; x0 error " + ", ".join(errors))


def jitter_and_recall(model, normalizer, classes, per_class: int, seed: int) -> None:
    """Print sample and data accelerations and the classifier's recall on the samples, per class."""
    classifier = MotionClassifier.from_pretrained(CLASSIFIER).eval()
    ids = torch.arange(len(classes)).repeat_interleave(per_class)
    samples = sample_classes(model, ids, generator=torch.Generator().manual_seed(seed))
    positions = features_to_positions(normalizer.unnormalize(samples))
    predicted = classifier.predict_proba(positions).argmax(-1)
    held_out = embedded_windows("test")
    data = features_to_positions(feature_windows(held_out).float())
    (sample_global, sample_local), (data_global, data_local) = acceleration(positions), acceleration(data)
    print(f"mean joint acceleration m/s^2 (global, root-relative): samples {sample_global:.1f}, {sample_local:.1f};"
          f" held-out data {data_global:.1f}, {data_local:.1f}")
    for c, name in enumerate(classes):
        chosen = ids == c
        print(f"{name:>10}: recall {float((predicted[chosen] == c).float().mean()):.2f}, root-relative acc "
              f"{acceleration(positions[chosen])[1]:.1f} (data {acceleration(data[held_out.labels == c])[1]:.1f})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", default=str(DEFAULT_MODEL_DIR))
    parser.add_argument("--per-class", type=int, default=12)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    pretrained = load_pretrained(args.model)
    model, normalizer, classes = pretrained.model, pretrained.normalizer, pretrained.classes
    denoising_errors(model, normalizer, classes, 32, args.seed)
    jitter_and_recall(model, normalizer, classes, args.per_class, args.seed)


if __name__ == "__main__":
    main()
