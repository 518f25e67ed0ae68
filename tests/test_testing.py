import torch
from diffusers import DDIMScheduler

from dpa_guidance.conversions import NoiseLevel
from dpa_guidance.testing import NULL_CLASS, GaussianClassModel


def dense_posterior(model, x, a, s, cls):
    """Posterior mean and log-likelihood with the full (L*D) covariance, written independently."""
    L, D = model.segment_length, model.num_channels
    S = torch.kron(model.covariance, torch.eye(D, dtype=torch.float64))
    mu = model.means[cls].reshape(-1)
    cov_x = a * a * S + s * s * torch.eye(L * D, dtype=torch.float64)
    resid = x.reshape(-1) - a * mu
    mean = mu + a * S @ torch.linalg.solve(cov_x, resid)
    loglik = torch.distributions.MultivariateNormal(a * mu, cov_x).log_prob(x.reshape(-1))
    return mean.reshape(L, D), loglik


def test_posterior_means_match_dense_computation():
    sched = DDIMScheduler(beta_schedule="squaredcos_cap_v2")
    model = GaussianClassModel(torch.tensor([[1.0, -1.0], [-0.5, 0.5]]), 6, alphas_cumprod=sched.alphas_cumprod)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(1, 6, 2, generator=g, dtype=torch.float64)
    abar = torch.tensor([0.4], dtype=torch.float64)
    level = NoiseLevel.from_alpha_bar(abar)
    a, s = level.alpha.item(), level.sigma.item()
    means, logliks = zip(*(dense_posterior(model, x[0], a, s, c) for c in range(2)))
    for c in range(2):
        torch.testing.assert_close(model.posterior_mean(x, level, torch.tensor([c]))[0], means[c])
    resp = torch.softmax(torch.stack(logliks), 0)
    uncond = resp[0] * means[0] + resp[1] * means[1]
    torch.testing.assert_close(model.posterior_mean(x, level, torch.tensor([NULL_CLASS]))[0], uncond)


def test_predictions_are_consistent_across_conventions():
    sched = DDIMScheduler(beta_schedule="squaredcos_cap_v2")
    means = torch.tensor([[1.0, -1.0], [-0.5, 0.5]])
    x = torch.randn(3, 6, 2, dtype=torch.float64)
    t = torch.tensor([100, 500, 900])
    x0 = GaussianClassModel(means, 6, alphas_cumprod=sched.alphas_cumprod)(x, t, torch.tensor([0, 1, -1]))
    eps = GaussianClassModel(means, 6, prediction_type="epsilon", alphas_cumprod=sched.alphas_cumprod)(
        x, t, torch.tensor([0, 1, -1]))
    abar = sched.alphas_cumprod[t].double().reshape(-1, 1, 1)
    torch.testing.assert_close(x, abar.sqrt() * x0 + (1 - abar).sqrt() * eps)


def test_exact_samples_have_the_class_statistics():
    sched = DDIMScheduler()
    model = GaussianClassModel(torch.tensor([[2.0, 0.0]]), 5, alphas_cumprod=sched.alphas_cumprod)
    samples = model.sample(0, 20000, torch.Generator().manual_seed(0))
    torch.testing.assert_close(samples.mean(0), model.means[0], atol=0.01, rtol=0)
    cov = torch.cov(samples[:, :, 0].T)
    torch.testing.assert_close(cov, model.covariance, atol=0.005, rtol=0)
