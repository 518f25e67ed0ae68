import pytest
import torch
from diffusers import DDIMScheduler

from dpa_guidance.testing import GaussianClassModel

CONVENTIONS = ("epsilon", "sample", "v_prediction")


def make_problem_tensors(B=2, K=4, L=8, D=5, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    shape = (B, K, L, D)
    return [torch.randn(shape, generator=g, dtype=dtype) for _ in range(4)]


@pytest.fixture
def ddim():
    return DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="sample", clip_sample=False)


def gaussian_model(scheduler, L=12, D=3, prediction_type="sample"):
    means = torch.tensor([[-1.0, 0.5, 0.0], [1.0, -0.5, 0.3], [0.0, 1.0, -1.0]])[:, :D]
    return GaussianClassModel(means, L, prediction_type=prediction_type, alphas_cumprod=scheduler.alphas_cumprod)


@pytest.fixture(scope="module")
def one_thread():
    """Tiny ops on a shared, loaded CPU run far faster on one thread than on several."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    """A tiny `dpa_edge` model folder (`test_edge_export.make_tiny_model_dir`), one per test module."""
    from test_edge_export import make_tiny_model_dir

    return make_tiny_model_dir(tmp_path_factory.mktemp("model"))
