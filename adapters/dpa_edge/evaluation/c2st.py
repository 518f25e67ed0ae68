"""A classifier two-sample test (Lopez-Paz & Oquab 2017): how well a classifier tells generated windows from real.

The instrument of the realism factorial beside the FIDs. It is of another kind than the motion critic (which
guides sampling) so that what was optimised is not what is measured: an L2-regularised logistic regression on
standardised per-window feature vectors (the FIDs' kinetic and geometric features, in the viewer's joint space,
where the critic reads the model's normalised features through a conv net), fitted after generation. Its accuracy
is cross-validated (k folds, real and generated windows balanced by a seeded subsample); 0.5 means the classifier
cannot tell them apart. The interval is Wilson's 95 % score interval of the pooled out-of-fold predictions.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize

__all__ = ["C2ST_FOLDS", "two_sample_test", "wilson_interval"]

C2ST_FOLDS = 5
L2 = 1e-2
Z_95 = 1.959963984540054


def wilson_interval(correct: int, total: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson's score interval of a binomial proportion ``correct / total``."""
    if total <= 0:
        raise ValueError(f"`total` must be > 0, got {total}")
    p = correct / total
    centre = (p + z * z / (2 * total)) / (1 + z * z / total)
    half = z * math.sqrt(p * (1 - p) / total + z * z / (4 * total * total)) / (1 + z * z / total)
    return centre - half, centre + half


def _fit_logistic(x: np.ndarray, y: np.ndarray, l2: float) -> np.ndarray:
    """Weights (D + 1,) of ``sigmoid([x, 1] w)`` minimising the mean log loss plus ``l2 |w[:-1]|^2``."""
    design = np.hstack([x, np.ones((len(x), 1))])
    sign = 2 * y - 1

    def loss(w):
        margin = sign * (design @ w)
        value = np.logaddexp(0, -margin).mean() + l2 * (w[:-1] ** 2).sum()
        grad = -(design * (sign * _sigmoid(-margin))[:, None]).mean(0)
        grad[:-1] += 2 * l2 * w[:-1]
        return value, grad

    return minimize(loss, np.zeros(design.shape[1]), jac=True, method="L-BFGS-B").x


def _sigmoid(v: np.ndarray) -> np.ndarray:
    return 0.5 * (1 + np.tanh(0.5 * v))


def two_sample_test(real: np.ndarray, generated: np.ndarray, *, folds: int = C2ST_FOLDS, seed: int = 0,
                    l2: float = L2) -> dict:
    """Cross-validated accuracy of telling ``generated`` (N, D) from ``real`` (M, D) feature rows.

    Returns ``{"accuracy", "interval": (lo, hi), "n": windows per side}``; the larger side is subsampled.
    """
    real, generated = np.asarray(real, dtype=np.float64), np.asarray(generated, dtype=np.float64)
    if real.ndim != 2 or generated.ndim != 2 or real.shape[1] != generated.shape[1]:
        raise ValueError(f"`real` and `generated` must be (N, D) feature rows of one D, got {real.shape} and "
                         f"{generated.shape}")
    n = min(len(real), len(generated))
    if n < folds:
        raise ValueError(f"the two-sample test needs at least {folds} windows a side ({folds} folds), got {n}")
    if not (np.isfinite(real).all() and np.isfinite(generated).all()):
        raise ValueError("the two-sample test's features hold NaN or inf")
    rng = np.random.default_rng(seed)
    x = np.vstack([real[rng.permutation(len(real))[:n]], generated[rng.permutation(len(generated))[:n]]])
    y = np.repeat([1.0, 0.0], n)
    fold = np.concatenate([rng.permutation(n) % folds, rng.permutation(n) % folds])  # stratified
    correct = 0
    for k in range(folds):
        train, test = fold != k, fold == k
        mean, std = x[train].mean(0), x[train].std(0) + 1e-8
        w = _fit_logistic((x[train] - mean) / std, y[train], l2)
        scores = np.hstack([(x[test] - mean) / std, np.ones((test.sum(), 1))]) @ w
        correct += int(((scores > 0) == (y[test] == 1)).sum())
    lo, hi = wilson_interval(correct, 2 * n)
    return {"accuracy": correct / (2 * n), "interval": (lo, hi), "n": n}
