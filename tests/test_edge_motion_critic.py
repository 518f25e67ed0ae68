"""The motion critic: trained on the training split against the model's own samples, its record, its gradient."""
import pytest
import torch
from edge_helpers import tiny_compare_inputs

from dpa_edge.data.windows import WindowSet
from dpa_edge.generation.motion_critic import CRITIC_SEED_OFFSET, MotionCritic, critic_examples, train_critic


def _windows(n=24, frames=8, classes=("everyday", "dance")):
    """Real-looking windows: small random joint turns about z, a walking root."""
    g = torch.Generator().manual_seed(0)
    angles = 0.1 * torch.randn(n, frames, 22, generator=g)
    c, s = angles.cos(), angles.sin()
    rot = torch.zeros(n, frames, 22, 3, 3)
    rot[..., 0, 0], rot[..., 0, 1], rot[..., 1, 0], rot[..., 1, 1], rot[..., 2, 2] = c, -s, s, c, 1
    root = torch.zeros(n, frames, 3)
    root[..., 0] = 0.03 * torch.arange(frames)
    root[..., 2] = 0.9
    labels = torch.arange(n) % len(classes)
    return WindowSet(rot, root, labels, tuple(classes), tuple(f"clip{i // 4}" for i in range(n)))


@pytest.fixture(scope="module")
def examples():
    windows = _windows()
    model, normalizer, _ = tiny_compare_inputs(windows)
    return critic_examples(model, normalizer, windows, num_inference_steps=3), windows


def test_examples_pair_each_real_window_with_a_sample_of_its_class(examples):
    ex, windows = examples
    n = len(windows)
    assert ex["x0"].shape == (2 * n, 8, 139) and torch.isfinite(ex["x0"]).all()
    assert ex["real"].tolist() == [True] * n + [False] * n
    assert ((ex["t"] >= 0) & (ex["t"] < 1000)).all()
    assert ex["group"][:n].unique().numel() == 6 and ex["group"][n:].unique().numel() == n  # real by clip
    assert CRITIC_SEED_OFFSET > 10_000_019 + 10**6  # beyond every evaluation seed and noise seed


def test_training_records_a_validation_split_by_clip_and_the_model(examples):
    ex, windows = examples
    critic, record = train_critic(ex, nfeats=139, model_sha="abc", classes=windows.classes, epochs=2, batch_size=16)
    assert record["validation_examples"] > 0
    assert record["train_examples"] + record["validation_examples"] == len(ex["x0"])
    assert 0 <= record["validation_balanced_accuracy"] <= 1
    assert critic.config.model_sha256 == "abc" and tuple(critic.config.classes) == windows.classes
    logits = critic(ex["x0"][:5], ex["t"][:5])
    assert logits.shape == (5,)


def test_the_critic_is_differentiable_in_x0_and_refuses_other_features(tmp_path):
    critic = MotionCritic(nfeats=139, window=8, hidden=8)
    x0 = torch.randn(3, 8, 139, requires_grad=True)
    critic(x0, torch.tensor([10, 500, 900])).sum().backward()
    assert x0.grad.abs().sum() > 0
    with pytest.raises(ValueError, match=r"\(N, frames, 139\)"):
        critic(torch.randn(3, 8, 151), torch.tensor([1, 2, 3]))
    critic.save_pretrained(tmp_path)
    again = MotionCritic.from_pretrained(tmp_path)
    t = torch.tensor([1, 2, 3])
    torch.testing.assert_close(again(x0.detach(), t), critic(x0.detach(), t))
