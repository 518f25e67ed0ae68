"""`MotionTransitionPipeline` under diffusers' own pipeline tests, adapted to a pipeline without images.

Written here after diffusers' ``tests/pipelines/test_pipelines_common.py`` (``PipelineTesterMixin``,
``PipelineLatentTesterMixin``, ``PipelineFromPipeTesterMixin``) and ``tests/pipelines/test_pipelines.py``
(``PipelineFastTests``, ``PipelineSlowTests``); every test names the one it follows. The tiny model folder of
`test_edge_export` stands in for diffusers' dummy components. Those that do not apply (no prompt batch, no
images, no accelerator, no hub) are listed in docs/diffusers_conventions.md with the reason.
"""

import inspect
import json

import pytest
import torch
from diffusers import DDIMScheduler, DDPMScheduler
from test_edge_export import make_tiny_model_dir

from dpa_edge import MotionTransitionPipeline, cli
from dpa_edge.pipeline import CALLBACK_TENSOR_INPUTS

PARAMS = frozenset({"source", "target", "num_segments", "guidance", "timeline", "continue_from"})
# diffusers' required_optional_params less num_images_per_prompt (one transition per call, no prompt batch)
REQUIRED_OPTIONAL = frozenset({"num_inference_steps", "generator", "latents", "output_type", "return_dict"})


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    return make_tiny_model_dir(tmp_path_factory.mktemp("model"))


@pytest.fixture
def components(model_dir):
    """diffusers' get_dummy_components: every component of the tiny model's pipeline."""
    return MotionTransitionPipeline.from_pretrained(model_dir).components


def make(components):
    pipe = MotionTransitionPipeline(**components)
    pipe.set_progress_bar_config(disable=True)
    return pipe


def inputs(seed=0, **overrides):
    """diffusers' get_dummy_inputs."""
    return {"source": "everyday", "target": "dance", "num_segments": 3, "num_inference_steps": 2,
            "generator": torch.Generator().manual_seed(seed), "output_type": "joints", **overrides}


def assert_close(a, b, tolerance=0.0):
    assert a.shape == b.shape and (a - b).abs().max() <= tolerance


# PipelineTesterMixin.test_save_load_local
def test_save_load_local(components, tmp_path, one_thread):
    pipe = make(components)
    output = pipe(**inputs())[0]
    pipe.save_pretrained(tmp_path, safe_serialization=False)
    loaded = MotionTransitionPipeline.from_pretrained(tmp_path)
    loaded.set_progress_bar_config(disable=True)
    assert_close(output, loaded(**inputs())[0])


# PipelineTesterMixin.test_pipeline_call_signature
def test_pipeline_call_signature():
    parameters = inspect.signature(MotionTransitionPipeline.__call__).parameters
    assert PARAMS <= set(parameters)
    optional = {name for name, p in parameters.items() if p.default is not inspect.Parameter.empty}
    assert REQUIRED_OPTIONAL <= optional


# PipelineTesterMixin.test_dict_tuple_outputs_equivalent
def test_dict_tuple_outputs_equivalent(components, one_thread):
    pipe = make(components)
    assert_close(pipe(**inputs())[0], pipe(**inputs(), return_dict=False)[0])
    as_tuple = pipe(**inputs(output_type="npz"), return_dict=False)
    assert isinstance(as_tuple, tuple) and torch.equal(as_tuple[0], pipe(**inputs(output_type="npz")).joints)


# PipelineTesterMixin.test_components_function
def test_components_function(components):
    pipe = make(components)
    assert set(pipe.components) == set(components)
    assert pipe.components["classes"] == ("everyday", "dance", "martial")


# PipelineTesterMixin.test_to_device and test_to_dtype
def test_to_device_and_dtype(components):
    pipe = make(components)
    pipe.to("cpu")
    assert all(c.device.type == "cpu" for c in pipe.components.values() if isinstance(c, torch.nn.Module))
    pipe.to(dtype=torch.float64)
    assert all(c.dtype == torch.float64 for c in pipe.components.values() if isinstance(c, torch.nn.Module))


# PipelineTesterMixin.test_callback_inputs
def test_callback_inputs(components, one_thread):
    pipe = make(components)
    assert list(pipe._callback_tensor_inputs) == list(CALLBACK_TENSOR_INPUTS)
    seen = []

    def subset(pipe, i, t, callback_kwargs):
        assert set(callback_kwargs) == {"latents"}
        seen.append(i)
        return callback_kwargs

    def everything(pipe, i, t, callback_kwargs):
        assert set(callback_kwargs) == set(pipe._callback_tensor_inputs)
        assert callback_kwargs["latents"].shape == callback_kwargs["denoised"].shape == (1, 3, 12, 4 + 3 + 6 * 22)
        assert callback_kwargs["weights"].shape == (1, 3)
        return callback_kwargs

    plain = pipe(**inputs(output_type="latent"))[0]
    assert torch.equal(pipe(**inputs(output_type="latent"), callback_on_step_end=subset)[0], plain)
    assert seen == [0, 1]
    pipe(**inputs(output_type="latent"), callback_on_step_end=everything,
         callback_on_step_end_tensor_inputs=pipe._callback_tensor_inputs)

    def zero_at_the_end(pipe, i, t, callback_kwargs):
        if i == pipe.num_timesteps - 1:
            callback_kwargs["latents"] = torch.zeros_like(callback_kwargs["latents"])
        return callback_kwargs

    output = pipe(**inputs(output_type="latent"), callback_on_step_end=zero_at_the_end)[0]
    assert output.abs().sum() == 0


# PipelineLatentTesterMixin.test_latents_input: given latents equal the generator's own draw
def test_latents_input(components, one_thread):
    pipe = make(components)
    drawn = pipe(**inputs(seed=4, output_type="latent"))[0]
    generator = torch.Generator().manual_seed(4)
    latents = torch.randn((1, 3, 12, 4 + 3 + 6 * 22), generator=generator)
    given = pipe(**inputs(output_type="latent"), latents=latents)
    given_again = pipe(**{**inputs(output_type="latent"), "generator": generator}, latents=latents[0])
    assert not torch.equal(given[0], drawn)  # another generator state for the per-step noise
    generator = torch.Generator().manual_seed(4)
    latents = torch.randn((1, 3, 12, 4 + 3 + 6 * 22), generator=generator)
    assert torch.equal(pipe(**{**inputs(output_type="latent"), "generator": generator}, latents=latents)[0], drawn)
    assert given_again[0].shape == drawn.shape
    with pytest.raises(ValueError, match=r"`latents` must be \(batch, segments, length, \*features\)"):
        pipe(**inputs(), latents=torch.zeros(3, 5, 139))


# PipelineTesterMixin.test_cfg: a guidance scale changes the output
def test_cfg(components, one_thread):
    pipe = make(components)
    assert (pipe(**inputs(), guidance_scale=1.0)[0] - pipe(**inputs(), guidance_scale=4.0)[0]).abs().max() > 0


# PipelineTesterMixin.test_dtype_alias and test_dtype_dict; PipelineFastTests.test_torch_dtype_and_dtype_raises
def test_dtype_alias_and_dict(components, tmp_path):
    make(components).save_pretrained(tmp_path, safe_serialization=False)
    assert MotionTransitionPipeline.from_pretrained(tmp_path, dtype=torch.float16).model.dtype == torch.float16
    assert MotionTransitionPipeline.from_pretrained(tmp_path, torch_dtype=torch.float16).model.dtype == torch.float16
    by_name = MotionTransitionPipeline.from_pretrained(tmp_path, dtype={"model": torch.bfloat16,
                                                                        "default": torch.float16})
    assert by_name.model.dtype == torch.bfloat16
    with pytest.raises(ValueError, match="passed both `dtype` and `torch_dtype`"):
        MotionTransitionPipeline.from_pretrained(tmp_path, dtype=torch.float16, torch_dtype=torch.float16)


# PipelineFromPipeTesterMixin.test_from_pipe_consistent_config (the pipeline to itself: there is no original
# pipeline class to go through) and test_from_pipe_consistent_forward_pass
def test_from_pipe_consistent_config_and_forward_pass(components, one_thread):
    pipe = make(components)
    output = pipe(**inputs())[0]
    again = MotionTransitionPipeline.from_pipe(pipe)
    again.set_progress_bar_config(disable=True)
    public = {k: v for k, v in pipe.config.items() if not k.startswith("_")}
    assert {k: v for k, v in again.config.items() if not k.startswith("_")} == public
    assert_close(again(**inputs())[0], output)
    assert_close(pipe(**inputs())[0], output)  # from_pipe leaves the original as it was
    swapped = MotionTransitionPipeline.from_pipe(pipe, scheduler=DDPMScheduler.from_config(pipe.scheduler.config))
    assert isinstance(swapped.scheduler, DDPMScheduler) and isinstance(pipe.scheduler, DDIMScheduler)


# PipelineTesterMixin.test_save_load_optional_components
def test_save_load_optional_components(components, tmp_path):
    pipe = make({**components, "metadata": None})
    assert pipe.metadata == {}
    pipe.save_pretrained(tmp_path / "saved")
    assert MotionTransitionPipeline.from_pretrained(tmp_path / "saved").metadata == {}
    with pytest.raises(ValueError, match="cannot save a pipeline without `train_config`"):
        make({**components, "train_config": None}).save_pretrained(tmp_path / "none")
    assert not (tmp_path / "none").exists()


# PipelineTesterMixin.test_loading_with_incorrect_variants_raises_error; test_serialization_with_variants (refused)
def test_variants_are_refused_by_name(components, tmp_path):
    pipe = make(components)
    with pytest.raises(ValueError, match=r"save_pretrained does not take variant"):
        pipe.save_pretrained(tmp_path / "variant", variant="fp16")
    assert not (tmp_path / "variant").exists()
    pipe.save_pretrained(tmp_path / "plain")
    with pytest.raises(ValueError, match="variant= is not supported: a model folder holds one set of weights"):
        MotionTransitionPipeline.from_pretrained(tmp_path / "plain", variant="fp16")


# PipelineFastTests.test_name_or_path
def test_name_or_path(model_dir, tmp_path):
    pipe = MotionTransitionPipeline.from_pretrained(model_dir)
    assert pipe.name_or_path == str(model_dir)
    pipe.save_pretrained(tmp_path)
    assert MotionTransitionPipeline.from_pretrained(tmp_path).name_or_path == str(tmp_path)


# PipelineFastTests.test_set_scheduler, test_set_scheduler_consistency; test_save_pipeline_change_config
def test_set_and_save_another_scheduler(components, tmp_path, one_thread):
    pipe = make(components)
    config = dict(pipe.scheduler.config)
    pipe.scheduler = DDPMScheduler.from_config(pipe.scheduler.config)
    assert isinstance(pipe.scheduler, DDPMScheduler)
    pipe.scheduler = DDIMScheduler.from_config(pipe.scheduler.config)
    assert {k: v for k, v in pipe.scheduler.config.items() if k in config} == config
    pipe.scheduler = DDPMScheduler.from_config(pipe.scheduler.config)
    pipe.save_pretrained(tmp_path)
    assert json.loads((tmp_path / "model_index.json").read_text())["scheduler"] == ["diffusers", "DDPMScheduler"]
    loaded = MotionTransitionPipeline.from_pretrained(tmp_path)
    assert isinstance(loaded.scheduler, DDPMScheduler)
    loaded.set_progress_bar_config(disable=True)
    assert torch.isfinite(loaded(**inputs())[0]).all()


# PipelineSlowTests.test_from_pretrained_hub_pass_model: a component passed to from_pretrained is used
def test_from_pretrained_takes_component_overrides(model_dir, tmp_path):
    scheduler = DDPMScheduler.from_config(MotionTransitionPipeline.from_pretrained(model_dir).scheduler.config)
    assert MotionTransitionPipeline.from_pretrained(model_dir, scheduler=scheduler).scheduler is scheduler
    make(MotionTransitionPipeline.from_pretrained(model_dir).components).save_pretrained(tmp_path)
    assert MotionTransitionPipeline.from_pretrained(tmp_path, scheduler=scheduler).scheduler is scheduler


# PipelineSlowTests.test_warning_unused_kwargs: an option the pipeline does not take is refused, not ignored
def test_unknown_options_are_refused_by_name(model_dir, tmp_path):
    with pytest.raises(cli.UsageError, match=r"from_pretrained does not take not_used; it takes the folder and "
                                             r"model, scheduler"):
        MotionTransitionPipeline.from_pretrained(model_dir, not_used=True)
    with pytest.raises(cli.UsageError, match=r"save_pretrained does not take push_to_hub"):
        MotionTransitionPipeline.from_pretrained(model_dir).save_pretrained(tmp_path / "hub", push_to_hub=True)
    assert not (tmp_path / "hub").exists()


# the first finding: 5 steps of EDGE's DDIM at eta 1 rounded 1 - abar_prev - sigma^2 below 0 (a NaN)
def test_every_method_samples_five_steps(components, one_thread):
    pipe = make(components)
    for method in ("mdpa", "sine"):
        out = pipe(**inputs(num_inference_steps=5, guidance=method))
        assert torch.isfinite(out.joints).all() and torch.isfinite(out.weights).all()
