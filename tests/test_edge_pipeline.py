"""`dpa_edge.MotionTransitionPipeline` with a tiny model folder: components, save/load, the CLI's outputs, errors."""

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from diffusers import DDIMScheduler, DiffusionPipeline
from test_edge_export import CLASSES, make_tiny_model_dir

from dpa_edge import DanceDecoder, MinMaxNormalizer, MotionTransitionOutput, MotionTransitionPipeline, cli
from dpa_edge.generation.preset import edge_scheduler
from dpa_edge.io.export import write_motion
from dpa_edge.model.pretrained import DEFAULT_MODEL_DIR
from dpa_edge.model.representation import feature_dim
from dpa_edge.pipeline import OUTPUT_TYPES
from dpa_guidance import ScheduleGuidance

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "motion_pipeline.py"
SMALL = {"num_segments": 3, "num_inference_steps": 2}


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    return make_tiny_model_dir(tmp_path_factory.mktemp("model"))


@pytest.fixture(scope="module")
def pipe(model_dir):
    pipeline = MotionTransitionPipeline.from_pretrained(model_dir)
    pipeline.set_progress_bar_config(disable=True)
    return pipeline


def seeded(seed=0):
    return torch.Generator().manual_seed(seed)


def public(config):
    return {key: value for key, value in config.items() if not key.startswith("_")}


def assert_same_output(a: MotionTransitionOutput, b: MotionTransitionOutput):
    assert list(a.keys()) == list(b.keys())
    for name in ("joints", "weights", "timesteps", "energy", "overlap_cost", "objective"):
        assert torch.equal(a[name], b[name]), name
    assert torch.equal(a.motion.features, b.motion.features)


def test_it_is_a_diffusion_pipeline_whose_parts_are_all_components(pipe):
    assert isinstance(pipe, DiffusionPipeline)
    assert sorted(pipe.components) == ["classes", "metadata", "model", "normalizer", "scheduler", "train_config"]
    assert isinstance(pipe.model, DanceDecoder) and isinstance(pipe.scheduler, DDIMScheduler)
    assert pipe.config.model == ("dpa_edge.model", "DanceDecoder")
    assert pipe.config.scheduler == ("diffusers", "DDIMScheduler")
    assert public(pipe.scheduler.config) == public(edge_scheduler().config)
    assert isinstance(pipe.normalizer, MinMaxNormalizer) and pipe.classes == tuple(CLASSES)
    assert pipe.device == torch.device("cpu")


def test_the_call_is_the_clis_transition_bit_for_bit(pipe, model_dir, tmp_path, one_thread):
    out = pipe("everyday", "dance", **SMALL, generator=seeded(5))
    transition = cli.generate_transition(cli.load_motion_model(model_dir), "everyday", "dance", "mdpa", 3, 2, seed=5,
                                         progress=False)  # fmt: skip
    assert torch.equal(out.joints, transition.motion.joints) and torch.equal(out.weights, transition.weights)
    assert torch.equal(out.energy, transition.result.energy[:, 0])
    cli_file = tmp_path / "cli.npz"
    assert cli.main(["transition", "--quiet", "--model", str(model_dir), "--source", "everyday", "--target", "dance",
                     "--segments", "3", "--steps", "2", "--seed", "5", "--out", str(cli_file)]) == 0  # fmt: skip
    ours = np.load(write_motion(tmp_path / "pipe.npz", out.motion, out.transition.records()))
    theirs = np.load(cli_file)
    assert sorted(ours.files) == sorted(theirs.files)
    for key in theirs.files:
        assert np.array_equal(ours[key], theirs[key]), key
    assert int(ours["seed"]) == 5 and str(ours["method"]) == "mdpa"


def test_the_clis_options_pass_through(pipe, model_dir, one_thread):
    motion_model = cli.load_motion_model(model_dir)
    options = {"guidance_scale": "edge_ramp", "lam": 0.5, "stitching": "copy"}
    out = pipe("everyday", "dance", 3, "sine", 2, seeded(1), **options)
    expected = cli.generate_transition(motion_model, "everyday", "dance", "sine", 3, 2, 1, progress=False, **options)
    assert torch.equal(out.joints, expected.motion.joints)
    assert out.transition.records()["stitching"] == "copy" and out.transition.method == "sine"
    streamed = pipe("everyday", "dance", 4, num_inference_steps=2, generator=seeded(2), window_segments=2)
    assert streamed.energy is None and "energy" not in streamed and streamed.weights.shape == (2, 4)
    expected = cli.generate_transition(motion_model, "everyday", "dance", num_segments=4, num_inference_steps=2,
                                       seed=2, progress=False, window_segments=2)  # fmt: skip
    assert torch.equal(streamed.joints, expected.motion.joints)


def test_a_guider_object_and_class_ids_give_the_named_methods_output(pipe, one_thread):
    by_name = pipe("everyday", "dance", guidance="sine", **SMALL, generator=seeded(3))
    guider = cli.make_guidance("sine")
    by_object = pipe(0, 1, guidance=guider, **SMALL, generator=seeded(3))
    assert_same_output(by_name, by_object)
    assert by_object.transition.method == "sine" and by_object.transition.source == "everyday"
    cosine = pipe("everyday", "dance", guidance=ScheduleGuidance("cosine"), **SMALL, generator=seeded(3))
    assert cosine.transition.method == "cosine" and cosine.transition.records()["stitching"] == "crossfade"


def test_a_timeline_and_a_continuation(pipe, tmp_path, one_thread):
    out = pipe(timeline=[("everyday", 0), (2, 2), ("dance", 3)], num_inference_steps=2, generator=seeded(0))
    assert out.weights.shape == (2, 4)
    assert out.transition.timeline == (("everyday", 0), ("martial", 2), ("dance", 3))
    clip = write_motion(tmp_path / "clip.npz", out.motion, out.transition.records())
    continued = pipe("dance", "everyday", 2, num_inference_steps=2, generator=seeded(0), continue_from=clip)
    assert continued.transition.known_frames == 12 and continued.transition.continued_from == str(clip)
    np.testing.assert_allclose(continued.joints[:12], out.joints[-12:], atol=1e-4)


def test_save_pretrained_round_trips_to_identical_outputs(pipe, tmp_path, one_thread):
    saved = pipe.save_pretrained(tmp_path / "saved")
    assert (saved / "model_index.json").is_file() and (saved / "scheduler" / "scheduler_config.json").is_file()
    index = json.loads((saved / "model_index.json").read_text())
    assert index["_class_name"] == "MotionTransitionPipeline" and index["model"] == ["dpa_edge.model", "DanceDecoder"]
    assert cli.load_motion_model(saved / "model").classes == tuple(CLASSES)  # a model folder of the project's layout
    loaded = MotionTransitionPipeline.from_pretrained(saved)
    loaded.set_progress_bar_config(disable=True)
    assert loaded.classes == pipe.classes and loaded.train_config == pipe.train_config
    assert loaded.metadata == pipe.metadata and public(loaded.scheduler.config) == public(pipe.scheduler.config)
    assert torch.equal(loaded.normalizer.scale, pipe.normalizer.scale)
    for a, b in zip(pipe.model.state_dict().values(), loaded.model.state_dict().values()):
        assert torch.equal(a, b)
    assert_same_output(pipe("everyday", "dance", **SMALL, generator=seeded(4)),
                       loaded("everyday", "dance", **SMALL, generator=seeded(4)))  # fmt: skip


def test_the_default_is_the_shipped_model_and_its_training_record_is_saved(tmp_path):
    default = MotionTransitionPipeline.from_pretrained()
    assert default.directory == DEFAULT_MODEL_DIR
    assert list(default.classes) == json.loads((DEFAULT_MODEL_DIR / "classes.json").read_text())
    loaded = MotionTransitionPipeline.from_pretrained(default.save_pretrained(tmp_path / "default"))
    assert loaded.metadata == default.metadata and loaded.metadata and loaded.train_config == default.train_config
    assert loaded.directory == tmp_path / "default" / "model"


def test_output_types(pipe, one_thread):
    joints = pipe("everyday", "dance", **SMALL, generator=seeded(0), output_type="joints")
    assert list(joints.keys()) == ["joints", "weights", "timesteps", "energy", "overlap_cost", "objective"]
    assert joints.motion is None and joints.transition is None
    npz = pipe("everyday", "dance", **SMALL, generator=seeded(0))
    assert torch.equal(joints.joints, npz.joints) and npz.joints.shape == (12 + 2 * 6, 22, 3)
    assert npz.motion.features.shape == (24, feature_dim(22))
    assert npz.transition.records()["weights"].shape == (2, 3)
    as_tuple = pipe("everyday", "dance", **SMALL, generator=seeded(0), output_type="joints", return_dict=False)
    assert isinstance(as_tuple, tuple) and torch.equal(as_tuple[0], joints.joints)
    assert OUTPUT_TYPES == ("npz", "joints", "latent")


REFUSED = {
    "output type": ({"output_type": "pil"}, ["unknown output_type 'pil'", "npz, joints"]),
    "class name": ({"target": "tango"}, ["unknown class 'tango'", "everyday, dance, martial"]),
    "class id": ({"target": 7}, ["unknown class id 7", "0: everyday, 1: dance, 2: martial"]),
    "method": ({"guidance": "cubic"}, ["unknown method 'cubic'", "mdpa, mdpa-adam, linear, sigmoid, sine"]),
    "guider options": ({"guidance": ScheduleGuidance("sine"), "lam": 2.0}, ["lam configure a named method"]),
    "one segment": ({"num_segments": 1}, ["`num_segments` must be at least 2"]),
    "negative segments": ({"num_segments": -1}, ["`num_segments` must be at least 2 (the source and the target "
                                                 "segment), got -1"]),
    "no steps": ({"num_inference_steps": 0}, ["`num_inference_steps` must be at least 1, got 0"]),
    "window": ({"num_segments": 4, "window_segments": 1}, ["`window_segments` must be at least 2 segments"]),
    "commit": ({"num_segments": 4, "window_segments": 3, "commit_segments": 3},
               ["`commit_segments` must be between 1 and `window_segments` - 1 = 2, got 3"]),
    "latents streamed": ({"window_segments": 2, "latents": torch.zeros(3, 12, 4)},
                         ["`latents` and `callback_on_step_end` need the whole sequence"]),
    "callback input": ({"callback_on_step_end": lambda *a: {}, "callback_on_step_end_tensor_inputs": ["noise"]},
                       ["`callback_on_step_end_tensor_inputs` ['noise'] are not among"]),
}


@pytest.mark.parametrize("case", list(REFUSED))
def test_mistakes_are_refused_with_the_valid_choices(pipe, case):
    overrides, messages = REFUSED[case]
    kwargs = {"source": "everyday", "target": "dance", **SMALL, **overrides}
    with pytest.raises(cli.UsageError) as error:
        pipe(**kwargs)
    for message in messages:
        assert message in str(error.value)


def test_a_guidance_of_another_type_is_refused(pipe):
    with pytest.raises(TypeError, match="a method name .* or a guider"):
        pipe("everyday", "dance", guidance=3, **SMALL)


def test_bad_folders_are_refused_naming_them(model_dir, tmp_path):
    cases = {"missing": ["does not exist"], "empty": ["is not a dpa_edge model directory"],
             "other": ["holds a StableDiffusionPipeline", "not a MotionTransitionPipeline"],
             "broken": ["model_index.json", "cannot be read as a JSON pipeline index"]}  # fmt: skip
    (tmp_path / "empty").mkdir()
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "model_index.json").write_text('{"_class_name": "StableDiffusionPipeline"}')
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "model_index.json").write_text("{not json")
    for name, messages in cases.items():
        with pytest.raises(cli.UsageError) as error:
            MotionTransitionPipeline.from_pretrained(tmp_path / name)
        assert str(tmp_path / name) in str(error.value)
        for message in messages:
            assert message in str(error.value), (name, str(error.value))


def test_a_feature_conditioned_model_is_refused(model_dir):
    loaded = cli.load_motion_model(model_dir)
    features = DanceDecoder(nfeats=loaded.model.config.nfeats, seq_len=12, latent_dim=16, ff_size=32, num_layers=1,
                            num_heads=2, cond_feature_dim=5)  # fmt: skip
    with pytest.raises(ValueError, match="conditioned on features"):
        MotionTransitionPipeline(features, edge_scheduler(), loaded.normalizer, CLASSES)
    with pytest.raises(ValueError, match="3 distinct names"):
        MotionTransitionPipeline(loaded.model, edge_scheduler(), loaded.normalizer, CLASSES[:2])


def load_example():
    spec = importlib.util.spec_from_file_location("motion_pipeline_example", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_example_runs(model_dir, tmp_path, capsys, one_thread):
    written = load_example().main(model=model_dir, segments=2, steps=2, out=tmp_path)
    assert written == tmp_path / "pipeline_transition.npz" and np.load(written)["joints"].shape == (18, 22, 3)
    printed = capsys.readouterr().out
    assert "joints (18, 22, 3)" in printed and "weights (2, 2)" in printed


@pytest.mark.slow
def test_the_example_runs_as_a_script(tmp_path):
    shutil.copy(EXAMPLE, tmp_path / EXAMPLE.name)
    done = subprocess.run([sys.executable, EXAMPLE.name], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "weights (20, 4)" in done.stdout and (tmp_path / "example_output" / "pipeline_transition.npz").is_file()
