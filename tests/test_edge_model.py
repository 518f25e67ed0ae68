import math
from pathlib import Path

import pytest
import torch

from dpa_edge.model.network import DanceDecoder, RotaryEmbedding

KEY_LIST = Path(__file__).parent / "data" / "edge_state_dict_keys.txt"
TINY = dict(nfeats=13, seq_len=30, latent_dim=32, ff_size=64, num_layers=2, num_heads=4, dropout=0.0)


def _edge_keys():
    lines = KEY_LIST.read_text().splitlines()
    assert lines[0].startswith("249 keys")
    return [
        (name, tuple(int(s) for s in shape.strip("()").split(",") if s.strip()))
        for name, shape in (line.split(" ", 1) for line in lines[1:])
    ]


def _model(**overrides):
    torch.manual_seed(0)
    config = {**TINY, "cond_feature_dim": 7, **overrides}
    return DanceDecoder(**config).eval()


def _inputs(batch=3, frames=30, seed=1, width=7):
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, frames, TINY["nfeats"], generator=generator)
    t = torch.randint(0, 1000, (batch,), generator=generator)
    cond = torch.randn(batch, frames, width, generator=generator)
    return x, t, cond


@pytest.mark.parametrize("cond_dim, params", [(4800, 49_464_471), (35, 47_024_791)])
def test_paper_sizes_match_edge_state_dict(cond_dim, params):
    with torch.device("meta"):
        model = DanceDecoder(cond_feature_dim=cond_dim)
    expected = [(k, (512, cond_dim) if k == "cond_projection.weight" else s) for k, s in _edge_keys()]
    assert [(k, tuple(v.shape)) for k, v in model.state_dict().items()] == expected
    assert sum(p.numel() for p in model.parameters()) == params
    assert [k for k, _ in model.named_buffers()].count("rotary.freqs") == 1
    assert sum(k.endswith("rotary.freqs") for k, _ in model.named_buffers()) == 11


def test_class_model_swaps_only_the_condition_projection():
    with torch.device("meta"):
        model = DanceDecoder(cond_feature_dim=None, num_classes=6, nfeats=139)
    names = dict((k, tuple(v.shape)) for k, v in model.state_dict().items())
    edge = dict(_edge_keys())
    assert set(edge) - set(names) == {"cond_projection.weight", "cond_projection.bias"}
    assert set(names) - set(edge) == {"class_embedding.weight"}
    assert names["class_embedding.weight"] == (6, 512)


def test_rotary_frequencies_and_adjacent_pair_rotation():
    rotary = RotaryEmbedding(8)
    torch.testing.assert_close(rotary.freqs, torch.tensor([10000.0 ** (-i / 8) for i in (0, 2, 4, 6)]))
    x = torch.zeros(5, 8)
    x[:, 2] = 1.0  # the first channel of pair 1
    rotated = rotary(x)
    angles = torch.arange(5.0) * rotary.freqs[1]
    torch.testing.assert_close(rotated[:, 2], angles.cos())
    torch.testing.assert_close(rotated[:, 3], angles.sin())
    assert rotated[:, [0, 1, 4, 5, 6, 7]].abs().max() == 0
    # q.k depends only on the position difference
    generator = torch.Generator().manual_seed(0)
    q, k = torch.randn(8, generator=generator), torch.randn(8, generator=generator)
    rq, rk = rotary(q.expand(10, 8)), rotary(k.expand(10, 8))
    torch.testing.assert_close(rq[3] @ rk[1], rq[7] @ rk[5])


def test_time_embedding_follows_edge():
    model = _model()
    t = torch.tensor([0.0, 17.0, 999.0])
    emb = model.time_mlp[0](t)
    freqs = torch.exp(torch.arange(16.0) * -(math.log(10000.0) / 15))
    torch.testing.assert_close(emb, torch.cat(((t[:, None] * freqs).sin(), (t[:, None] * freqs).cos()), -1))


def test_forward_shape_determinism_and_memory_tokens():
    model = _model()
    x, t, cond = _inputs()
    keys = []
    hook = model.norm_cond.register_forward_hook(lambda module, args, output: keys.append(output.shape))
    out = model(x, t, cond)
    hook.remove()
    assert out.shape == x.shape
    assert keys == [torch.Size([3, 32, 32])]  # 30 condition tokens + 2 time tokens
    torch.testing.assert_close(model(x, t, cond), out, rtol=0, atol=0)


def test_null_condition_paths():
    model = _model()
    x, t, cond = _inputs()
    uncond = model(x, t, cond, cond_drop_prob=1.0)
    cond_out = model(x, t, cond)
    assert (uncond - cond_out).abs().max() > 1e-3
    torch.testing.assert_close(model(x, t, torch.randn_like(cond), cond_drop_prob=1.0), uncond)
    none_kept = torch.zeros(3, dtype=torch.bool)
    torch.testing.assert_close(model(x, t, cond, keep_mask=none_kept), uncond)
    mixed = model(x, t, cond, keep_mask=torch.tensor([True, False, True]))
    torch.testing.assert_close(mixed[[0, 2]], cond_out[[0, 2]], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(mixed[1], uncond[1], atol=1e-5, rtol=1e-5)
    # dropped items may carry anything, even NaN
    poisoned = cond.clone()
    poisoned[1] = float("nan")
    torch.testing.assert_close(model(x, t, poisoned, keep_mask=torch.tensor([True, False, True])), mixed)


def test_random_condition_drop_is_seeded():
    model = _model()
    x, t, cond = _inputs(batch=16)
    first = model(x, t, cond, cond_drop_prob=0.5, generator=torch.Generator().manual_seed(3))
    again = model(x, t, cond, cond_drop_prob=0.5, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(first, again, rtol=0, atol=0)
    uncond, conditioned = model(x, t, cond, cond_drop_prob=1.0), model(x, t, cond)
    dropped = (first - uncond).flatten(1).abs().max(1).values < 1e-5
    kept = (first - conditioned).flatten(1).abs().max(1).values < 1e-5
    assert (dropped ^ kept).all() and 0 < dropped.sum() < 16


def test_guided_forward_is_edge_cfg():
    model = _model()
    x, t, cond = _inputs()
    uncond, conditioned = model(x, t, cond, cond_drop_prob=1.0), model(x, t, cond)
    guided = model.guided_forward(x, t, cond, guidance_weight=2.0)
    torch.testing.assert_close(guided, uncond + 2.0 * (conditioned - uncond), atol=1e-5, rtol=1e-5)


def test_class_conditioning():
    model = _model(cond_feature_dim=None, num_classes=4)
    x, t, _ = _inputs()
    ids = torch.tensor([0, 3, 1])
    out = model(x, t, ids)
    assert out.shape == x.shape
    assert (out[0] - model(x, t, torch.tensor([2, 3, 1]))[0]).abs().max() > 1e-4
    keep = torch.tensor([True, False, True])
    masked = model(x, t, torch.tensor([0, -1, 1]), keep_mask=keep)
    torch.testing.assert_close(masked[1], model(x, t, ids, cond_drop_prob=1.0)[1], atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match=r"class id 4 out of range: valid ids are 0\.\.3"):
        model(x, t, torch.tensor([0, 4, 1]))
    with pytest.raises(ValueError, match=r"class id -1 out of range"):
        model(x, t, torch.tensor([0, -1, 1]))
    with pytest.raises(TypeError, match="integer class ids"):
        model(x, t, torch.zeros(3))


def test_class_model_learns_through_the_embedding():
    model = _model(cond_feature_dim=None, num_classes=4).train()
    x, t, _ = _inputs()
    model(x, t, torch.tensor([0, 3, 1])).square().mean().backward()
    assert model.class_embedding.weight.grad[[0, 1, 3]].abs().sum() > 0
    assert model.class_embedding.weight.grad[2].abs().sum() == 0


def test_shorter_sequences_and_scalar_timestep():
    model = _model()
    x, _, cond = _inputs(frames=12)
    assert model(x, torch.tensor(500), cond).shape == (3, 12, 13)


def test_bad_inputs_are_named():
    model = _model()
    x, t, cond = _inputs()
    with pytest.raises(ValueError, match=r"`cond` must be \(batch, frames, cond_feature_dim\) = \(3, 30, 7\)"):
        model(x, t, cond[..., :5])
    with pytest.raises(ValueError, match=r"`x` must be \(batch, frames, 13\), got \(3, 30, 12\)"):
        model(x[..., :12], t, cond)
    with pytest.raises(ValueError, match="1 to seq_len=30 frames, got 31"):
        model(torch.zeros(3, 31, 13), t, torch.zeros(3, 31, 7))
    with pytest.raises(ValueError, match=r"`t` must be a scalar or \(3,\)"):
        model(x, t[:2], cond)
    with pytest.raises(ValueError, match="`keep_mask` must be a \\(3,\\) bool tensor"):
        model(x, t, cond, keep_mask=torch.ones(3))
    with pytest.raises(ValueError, match="`cond_drop_prob` must be in"):
        model(x, t, cond, cond_drop_prob=1.5)


def test_bad_configs_are_named():
    with pytest.raises(ValueError, match="exactly one of `cond_feature_dim`"):
        DanceDecoder(**TINY, num_classes=3)
    with pytest.raises(ValueError, match="divisible by `num_heads`=5"):
        DanceDecoder(**{**TINY, "num_heads": 5})
    with pytest.raises(ValueError, match="`num_layers` must be a positive int"):
        DanceDecoder(**{**TINY, "num_layers": 0})


@pytest.mark.parametrize("conditioning", [{"cond_feature_dim": 7}, {"cond_feature_dim": None, "num_classes": 3}])
def test_save_pretrained_round_trip(tmp_path, conditioning):
    model = _model(**conditioning)
    x, t, cond = _inputs()
    if model.is_class_conditional:
        cond = torch.tensor([2, 0, 1])
    model.save_pretrained(tmp_path)
    assert (tmp_path / "config.json").is_file() and (tmp_path / "diffusion_pytorch_model.safetensors").is_file()
    loaded = DanceDecoder.from_pretrained(tmp_path).eval()
    public = [k for k in model.config if not k.startswith("_")]
    assert {k: loaded.config[k] for k in public} == {k: model.config[k] for k in public}
    torch.testing.assert_close(loaded(x, t, cond), model(x, t, cond), rtol=0, atol=0)
    torch.testing.assert_close(loaded(x, t, cond, cond_drop_prob=1.0), model(x, t, cond, cond_drop_prob=1.0))


def _reference_forward(sd, x, t, cond, keep, heads):
    """DanceDecoder written out from FACTS.md with plain tensor ops on the state dict (no nn modules)."""
    F_ = torch.nn.functional

    def linear(h, name):
        return h @ sd[f"{name}.weight"].T + sd[f"{name}.bias"]

    def norm(h, name):
        return F_.layer_norm(h, h.shape[-1:], sd[f"{name}.weight"], sd[f"{name}.bias"])

    def rotate(h):
        freqs = sd["rotary.freqs"]
        angles = (torch.arange(h.shape[1], dtype=torch.float32)[:, None] * freqs).repeat_interleave(2, -1)
        pairs = h.reshape(*h.shape[:-1], -1, 2)
        half = torch.stack((-pairs[..., 1], pairs[..., 0]), -1).reshape(h.shape)
        return h * angles.cos() + half * angles.sin()

    def attention(q, k, v, name):
        w, b = sd[f"{name}.in_proj_weight"].chunk(3), sd[f"{name}.in_proj_bias"].chunk(3)
        q, k, v = (a @ wi.T + bi for a, wi, bi in zip((q, k, v), w, b))
        split = lambda a: a.reshape(a.shape[0], a.shape[1], heads, -1).transpose(1, 2)  # noqa: E731
        q, k, v = split(q), split(k), split(v)
        scores = (q @ k.transpose(-1, -2) / math.sqrt(q.shape[-1])).softmax(-1)
        out = (scores @ v).transpose(1, 2).reshape(q.shape[0], -1, heads * q.shape[-1])
        return linear(out, f"{name}.out_proj")

    def ff(h, name):
        return linear(F_.gelu(linear(h, f"{name}.linear1")), f"{name}.linear2")

    def film(h, vector, name):
        scale, shift = linear(F_.mish(vector), f"{name}.block.1")[:, None].chunk(2, -1)
        return (scale + 1) * h + shift

    d = sd["input_projection.weight"].shape[0]
    half = d // 2
    freqs = torch.exp(torch.arange(half) * -(math.log(10000.0) / (half - 1)))
    t_emb = torch.cat(((t[:, None] * freqs).sin(), (t[:, None] * freqs).cos()), -1)
    t_hidden = F_.mish(linear(t_emb, "time_mlp.1"))
    tokens = linear(cond, "cond_projection") if cond.is_floating_point() else sd["class_embedding.weight"][
        cond.clamp(min=0)][:, None].expand(-1, x.shape[1], -1)  # a class token on every frame
    for i in range(2):
        name = f"cond_encoder.{i}"
        h = norm(tokens, f"{name}.norm1")
        tokens = tokens + attention(rotate(h), rotate(h), h, f"{name}.self_attn")
        tokens = tokens + ff(norm(tokens, f"{name}.norm2"), name)
    tokens = torch.where(keep[:, None, None], tokens, sd["null_cond_embed"])
    pooled = tokens.mean(1)
    p = "non_attn_cond_projection"
    cond_hidden = linear(F_.silu(linear(norm(pooled, f"{p}.0"), f"{p}.1")), f"{p}.3")
    cond_hidden = torch.where(keep[:, None], cond_hidden, sd["null_cond_hidden"])
    vector = linear(t_hidden, "to_time_cond.0") + cond_hidden
    t_tokens = linear(t_hidden, "to_time_tokens.0").reshape(x.shape[0], 2, d)
    memory = norm(torch.cat((tokens, t_tokens), 1), "norm_cond")
    h_x = linear(x, "input_projection")
    layer = 0
    while f"seqTransDecoder.stack.{layer}.norm1.weight" in sd:
        name = f"seqTransDecoder.stack.{layer}"
        h = norm(h_x, f"{name}.norm1")
        h_x = h_x + film(attention(rotate(h), rotate(h), h, f"{name}.self_attn"), vector, f"{name}.film1")
        h = norm(h_x, f"{name}.norm2")
        h_x = h_x + film(
            attention(rotate(h), rotate(memory), memory, f"{name}.multihead_attn"), vector, f"{name}.film2"
        )
        h_x = h_x + film(ff(norm(h_x, f"{name}.norm3"), name), vector, f"{name}.film3")
        layer += 1
    return linear(h_x, "final_layer")


def test_forward_matches_a_plain_tensor_reference():
    model = _model()
    x, t, cond = _inputs()
    keep = torch.tensor([True, False, True])
    with torch.no_grad():
        expected = _reference_forward(model.state_dict(), x, t.float(), cond, keep, heads=4)
        torch.testing.assert_close(model(x, t, cond, keep_mask=keep), expected, atol=1e-5, rtol=1e-4)


def test_class_model_matches_the_plain_reference_with_the_token_on_every_frame():
    # The model runs the condition path once per distinct (kept, class, t); the reference runs it per item, with
    # the class token repeated over the frames through the whole encoder.
    model = _model(cond_feature_dim=None, num_classes=4)
    x, _, _ = _inputs(batch=6)
    t = torch.tensor([5, 5, 5, 700, 700, 5])
    ids = torch.tensor([2, 2, 0, 2, -1, -1])
    keep = torch.tensor([True, True, True, True, False, False])
    with torch.no_grad():
        expected = _reference_forward(model.state_dict(), x, t.float(), ids, keep, heads=4)
        torch.testing.assert_close(model(x, t, ids, keep_mask=keep), expected, atol=1e-5, rtol=1e-4)
        alone = torch.cat([model(x[i : i + 1], t[i : i + 1], ids[i : i + 1], keep_mask=keep[i : i + 1])
                           for i in range(6)])
        torch.testing.assert_close(model(x, t, ids, keep_mask=keep), alone, atol=1e-5, rtol=1e-4)


def test_preconditioning_starts_from_the_identity_and_keeps_edge_keys(tmp_path):
    from dpa_edge import edge_scheduler
    from dpa_edge.model.network import cosine_alphas_cumprod

    torch.testing.assert_close(cosine_alphas_cumprod(), edge_scheduler().alphas_cumprod, atol=1e-6, rtol=0)
    plain = _model()
    pre = _model(sigma_data=0.5)
    assert list(pre.state_dict()) == list(plain.state_dict())  # the schedule is not a parameter
    pre.load_state_dict(plain.state_dict())
    x, _, cond = _inputs()
    with torch.no_grad():
        # At t = 0 (noise std 0.01) c_skip ~ 1 and c_out ~ 0.02: the output is the input up to the net's share.
        net = plain(x / math.sqrt(float(cosine_alphas_cumprod()[0]) * 0.25 + 1 - float(cosine_alphas_cumprod()[0])),
                    torch.zeros(3, dtype=torch.long), cond)
        out = pre(x, torch.zeros(3, dtype=torch.long), cond)
        assert (out - x).abs().max() < 0.05 * net.abs().max() + 1e-3
        # At t = 999 (pure noise) the skip vanishes and the output is sigma_data times the net.
        late = pre(x, torch.full((3,), 999), cond)
        torch.testing.assert_close(late, 0.5 * plain(x / math.sqrt(float(1 - cosine_alphas_cumprod()[999]) + 0.25
                                                                   * float(cosine_alphas_cumprod()[999])),
                                                     torch.full((3,), 999), cond), atol=1e-3, rtol=1e-3)
    pre.save_pretrained(tmp_path)
    assert DanceDecoder.from_pretrained(tmp_path).config.sigma_data == 0.5
    with pytest.raises(ValueError, match="`sigma_data` must be a positive number"):
        _model(sigma_data=-1.0)
    with pytest.raises(ValueError, match="integer timesteps in"):
        pre(x, torch.full((3,), 1000), cond)
