"""A compiled model and bfloat16 autocast (`dpa_edge.model.compile`): accepted where the model is, refused if unfit."""

import json

import pytest
import torch
from edge_helpers import run
from test_golden import GOLDEN, summary

from dpa_edge.cli import load_motion_model
from dpa_edge.generation.sampler import edge_sampling_preset, make_model_fn, null_condition
from dpa_edge.model import DanceDecoder
from dpa_edge.model import compile as speed
from dpa_edge.pipeline import MotionTransitionPipeline


def _tiny(seed: int = 0) -> DanceDecoder:
    torch.manual_seed(seed)
    return DanceDecoder(nfeats=139, seq_len=8, latent_dim=16, ff_size=32, num_layers=1, num_heads=2,
                        cond_feature_dim=None, num_classes=3).eval()


def _call(model, batch: int = 9) -> tuple[torch.Tensor, ...]:
    generator = torch.Generator().manual_seed(1)
    x = torch.randn(batch, 8, 139, generator=generator)
    third = torch.arange(batch) % 3
    return x, torch.full((batch,), 500), torch.where(third == 2, -1, third)


class Forwarding(torch.nn.Module):
    """A wrapper that forwards the model's call (as DataParallel does), keeping it as ``.module``."""

    def __init__(self, module: torch.nn.Module) -> None:
        super().__init__()
        self.module = module

    def forward(self, *args, **kwargs):
        return self.module(*args, **kwargs)

    def __getattr__(self, name):
        try:
            return super().__getattr__(name)
        except AttributeError:
            return getattr(self.module, name)


def test_the_model_fn_takes_a_compiled_or_forwarding_wrapper_and_refuses_other_objects():
    model = _tiny()
    x, t, cond = _call(model)
    with torch.no_grad():
        eager = make_model_fn(model)(x, t, cond)
        forwarded = make_model_fn(Forwarding(model))(x, t, cond)
    assert torch.equal(eager, forwarded)
    make_model_fn(torch.compile(model))  # accepted (compiles only when called)
    with pytest.raises(TypeError, match="must be a DanceDecoder .* got Linear"):
        make_model_fn(torch.nn.Linear(2, 2))
    with pytest.raises(TypeError, match="got Forwarding of Linear"):
        make_model_fn(Forwarding(torch.nn.Linear(2, 2)))


def test_the_pipeline_takes_the_diffusers_way_of_compiling_and_checks_the_model_it_is_given(tmp_path):
    pipe = MotionTransitionPipeline.from_pretrained()
    original = pipe.model
    pipe.model = torch.compile(pipe.model)
    preset = pipe._sampling_preset()  # the check every call makes; the TypeError of issue 31 came from here
    assert preset.sampler.segment_length == original.config.seq_len
    assert speed.unwrap_model(pipe.model) is original
    reloaded = MotionTransitionPipeline.from_pretrained(pipe.save_pretrained(tmp_path / "saved"))
    assert type(reloaded.model) is DanceDecoder  # saved unwrapped, as diffusers saves a compiled module
    assert all(torch.equal(a, b) for a, b in zip(reloaded.model.state_dict().values(),
                                                 original.state_dict().values()))
    pipe.model = torch.nn.Linear(2, 2)
    with pytest.raises(TypeError, match="dpa_edge DanceDecoder"):
        pipe._sampling_preset()


def test_the_forward_traces_as_one_graph_without_breaks():
    model = _tiny()
    x, t, cond = _call(model)
    keep = cond != -1
    with torch.no_grad():
        explained = torch._dynamo.explain(model)(x, t, cond, keep_mask=keep)
    assert (explained.graph_count, explained.graph_break_count) == (1, 0), explained.break_reasons


def test_compile_model_is_one_wrapper_per_model_and_falls_back_in_one_line(monkeypatch):
    model = _tiny()
    compiled = speed.compile_model(model)
    assert isinstance(compiled, torch._dynamo.eval_frame.OptimizedModule)
    assert speed.compile_model(model) is compiled and speed.compile_model(compiled) is compiled
    lines = []
    monkeypatch.setattr(torch._inductor.config.cpp, "cxx", ("no-such-c++-compiler",))
    assert speed.compile_unavailable("cpu").startswith("no C++ compiler")
    assert speed.compile_model(_tiny(1), say=lines.append).__class__ is DanceDecoder
    assert len(lines) == 1 and "runs eagerly" in lines[0]
    with pytest.raises(TypeError):
        speed.compile_model(torch.nn.Linear(2, 2))


@pytest.mark.parametrize("native", [False, True])
def test_bfloat16_is_refused_by_name_without_native_support(monkeypatch, native):
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: native)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    assert speed.resolve_dtype("float32") is None
    with pytest.raises(speed.UnsupportedDtype, match="float32, bfloat16"):
        speed.resolve_dtype("float16")
    if native:
        assert speed.resolve_dtype("bfloat16") is torch.bfloat16
        return
    capability = torch.backends.cpu.get_cpu_capability()
    with pytest.raises(speed.UnsupportedDtype, match=f"AVX512-BF16 or AMX.*a CPU with {capability}.*float32"):
        speed.resolve_dtype("bfloat16")
    assert speed.resolve_dtype("bfloat16", allow_emulated=True) is torch.bfloat16


def test_cli_refuses_bfloat16_without_native_support_and_writes_nothing(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(speed, "native_bfloat16", lambda device="cpu": (False, "a CPU with AVX2"))
    out = tmp_path / "t.npz"
    code, _, err = run(capsys, "transition", "--source", "everyday", "--target", "dance", "--dtype", "bfloat16",
                       "--out", out)
    assert code == 2 and "this is a CPU with AVX2" in err and "--dtype float32" in err and not out.exists()


def test_compare_refuses_bfloat16_without_native_support_before_any_work(monkeypatch, capsys):
    from dpa_edge.evaluation import compare as evaluate

    monkeypatch.setattr(speed, "native_bfloat16", lambda device="cpu": (False, "a CPU with AVX2"))
    assert evaluate.main(["--dtype", "bfloat16", "--num-clips", "10"]) == 2
    assert "this is a CPU with AVX2" in capsys.readouterr().err


def test_bfloat16_autocast_reaches_the_model_and_returns_float32():
    model = _tiny()
    x, t, cond = _call(model)
    with torch.no_grad():
        full = make_model_fn(model)(x, t, cond)
        half = make_model_fn(model, torch.bfloat16)(x, t, cond)
    error = float((half - full).abs().max() / full.abs().max())
    assert half.dtype == torch.float32 and 1e-4 < error < 5e-2  # bfloat16's 8 bits of mantissa, not float32's


def test_the_evaluation_config_records_and_checks_the_speed_options():
    from dpa_edge.evaluation.compare import CompareConfig, build_parser

    args = build_parser().parse_args(["--compile", "--dtype", "float32"])
    assert args.compile and args.dtype == "float32"
    with pytest.raises(ValueError, match="dtype"):
        CompareConfig(dtype="float16")


@pytest.mark.slow
def test_a_compiled_model_samples_the_golden_case():
    """The golden case, the model compiled: within float rounding of the saved eager outputs (minutes to compile)."""
    saved = json.loads(GOLDEN.read_text())["mdpa/crossfade"]
    now = summary("mdpa", "crossfade", compiled=True)
    for key in ("sum", "abs_sum", "energy_sum"):
        assert now[key] == pytest.approx(saved[key], rel=1e-4, abs=1e-4), key
    torch.testing.assert_close(torch.tensor(now["sample"]), torch.tensor(saved["sample"]), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(torch.tensor(now["weights"]), torch.tensor(saved["weights"]), rtol=1e-5, atol=1e-5)


@pytest.mark.slow
def test_a_compiled_model_in_a_sampler_preset_matches_eager_within_rounding():
    model = load_motion_model(None).model
    compiled = speed.compile_model(model)
    results = []
    for denoiser in (model, compiled):
        sampler = edge_sampling_preset(denoiser).sampler
        results.append(sampler.sample(null=null_condition(model), source=torch.tensor(0), target=torch.tensor(1),
                                      num_segments=3, feature_dim=model.config.nfeats, num_inference_steps=4,
                                      generator=torch.Generator().manual_seed(0), progress=False).segments)
    torch.testing.assert_close(results[1], results[0], rtol=1e-4, atol=1e-4)
