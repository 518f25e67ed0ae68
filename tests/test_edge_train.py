import json
import os
import signal
from dataclasses import replace

import pytest
import torch

import dpa_edge.training.train as training
from dpa_edge.data import WindowSet
from dpa_edge.generation.sampler import sample_classes
from dpa_edge.model.folder import TRAINING_FILE
from dpa_edge.model.network import DanceDecoder
from dpa_edge.model.pretrained import DEFAULT_MODEL_DIR, MODEL_FILES, load_default, load_pretrained
from dpa_edge.model.rotations import axis_angle_to_matrix
from dpa_edge.training.command import main
from dpa_edge.training.train import (
    PRESETS,
    TrainConfig,
    load_checkpoint,
    prepare_data,
    preset,
    save_checkpoint,
    train,
    training_step,
)

FRAMES = 8
TINY = TrainConfig(num_layers=1, latent_dim=16, num_heads=2, ff_size=32, window=FRAMES, stride=4, batch_size=8,
                   max_steps=6, checkpoint_every=3, log_every=2, dropout=0.1)


@pytest.fixture(scope="module")
def windows():
    g = torch.Generator().manual_seed(0)
    n = 24
    rotations = axis_angle_to_matrix(0.3 * torch.randn(n, FRAMES, 22, 3, generator=g))
    roots = torch.cumsum(0.01 * torch.randn(n, FRAMES, 3, generator=g), dim=1) + torch.tensor([0.0, 0.0, 0.9])
    return WindowSet(rotations, roots, torch.arange(n) % 3, ("a", "b", "c"), tuple(f"clip{i}" for i in range(n)))


def run(config, out, windows, **kwargs):
    return train(config, out, windows=windows, quiet=True, **kwargs)


# ----------------------------------------------------------------------------------------------- config


def test_config_round_trips_through_dict_and_json(tmp_path):
    for config in PRESETS.values():
        assert TrainConfig.from_dict(config.to_dict()) == config
        assert TrainConfig.from_json(config.to_json(tmp_path / "c.json")) == config
    assert PRESETS["paper"].num_layers == 8 and PRESETS["paper"].batch_size == 512
    assert PRESETS["paper"].window == 150 and PRESETS["paper"].num_classes is None  # any subset of the genres


def test_config_errors_name_the_argument_and_the_choices():
    with pytest.raises(ValueError, match=r"`config` must be one of \['default', 'paper'\], got 'big'"):
        preset("big")
    with pytest.raises(ValueError, match="`optimizer` must be one of"):
        replace(TINY, optimizer="sgd")
    with pytest.raises(ValueError, match="unknown TrainConfig fields"):
        TrainConfig.from_dict({"layers": 3})
    with pytest.raises(ValueError, match="`batch_size` must be an integer >= 1"):
        replace(TINY, batch_size=0)


def test_main_reports_a_bad_config_name(tmp_path, capsys):
    assert main(["--config", "huge", "--out", str(tmp_path)]) == 2
    assert "must be one of ['default', 'paper']" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------- steps


def test_one_training_step_lowers_the_loss_on_a_fixed_batch(windows):
    config = replace(TINY, num_classes=3, dropout=0.0)
    data = prepare_data(windows, config)
    torch.manual_seed(0)
    model = DanceDecoder(**config.model_kwargs(data.features.shape[-1], 3, data.sigma_data))
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    x0, labels, scheduler = data.features[:8], data.labels[:8], training.noise_scheduler(config)

    def loss():
        return training_step(model, x0, labels, scheduler, config, torch.Generator().manual_seed(1)).total

    before = loss()
    before.backward()
    optimizer.step()
    assert loss().item() < before.item()


def test_resume_repeats_an_uninterrupted_run_exactly(tmp_path, windows):
    for optimizer in ("adan", "adamw"):
        config = replace(TINY, optimizer=optimizer)
        run(config, tmp_path / f"{optimizer}-full", windows)
        first = run(replace(config, max_steps=3), tmp_path / f"{optimizer}-split", windows)
        assert first.step == 3
        resumed = run(config, tmp_path / f"{optimizer}-split", windows, resume=True)
        assert resumed.step == 6
        full = load_checkpoint(tmp_path / f"{optimizer}-full" / training.CHECKPOINT_FILE)
        split = load_checkpoint(tmp_path / f"{optimizer}-split" / training.CHECKPOINT_FILE)
        for part in ("model", "ema"):
            assert all(torch.equal(full[part][k], split[part][k]) for k in full[part]), (optimizer, part)


def test_resume_refuses_a_changed_config_and_a_fresh_run_refuses_an_old_one(tmp_path, windows):
    run(replace(TINY, max_steps=2), tmp_path, windows)
    with pytest.raises(ValueError, match=r"differs from the checkpoint's in \['learning_rate'\]"):
        run(replace(TINY, learning_rate=1e-3), tmp_path, windows, resume=True)
    with pytest.raises(ValueError, match="already holds a run"):
        run(TINY, tmp_path, windows)
    with pytest.raises(FileNotFoundError, match="drop --resume"):
        run(TINY, tmp_path / "empty", windows, resume=True)


def test_init_from_starts_a_new_run_at_an_exported_model(tmp_path, windows):
    run(TINY, tmp_path / "base", windows)
    exported = tmp_path / "base" / training.MODEL_SUBDIR
    half = WindowSet(windows.local_rotations[:12], windows.root_positions[:12] * 2, windows.labels[:12],
                     windows.classes, windows.clip_names[:12])  # other statistics than the base's data
    tuned = run(replace(TINY, max_steps=2), tmp_path / "tuned", half, init_from=exported)
    assert tuned.step == 2  # a fresh step count (the base ran 6)
    base_model, base_normalizer = training.load_model_with_normalizer(exported)
    tuned_model, tuned_normalizer = training.load_model_with_normalizer(tuned.model_dir)
    assert torch.equal(base_normalizer.data_min, tuned_normalizer.data_min)  # the model's own normalisation
    base, after = base_model.state_dict(), tuned_model.state_dict()
    change = max((after[k] - base[k]).abs().max().item() for k in base)
    assert 0 < change < 0.1  # two small steps from the exported weights, not a fresh initialisation
    assert json.loads((tuned.model_dir / TRAINING_FILE).read_text())["init_from"] == str(exported)


def test_init_from_refuses_another_architecture_other_classes_and_resume(tmp_path, windows):
    run(TINY, tmp_path / "base", windows)
    exported = tmp_path / "base" / training.MODEL_SUBDIR
    with pytest.raises(ValueError, match=r"differs in \['latent_dim'\] \(latent_dim=16\)"):
        run(replace(TINY, latent_dim=32), tmp_path / "wide", windows, init_from=exported)
    renamed = WindowSet(windows.local_rotations, windows.root_positions, windows.labels, ("a", "b", "z"),
                        windows.clip_names)
    with pytest.raises(ValueError, match=r"has classes \['a', 'b', 'c'\] but the data has \['a', 'b', 'z'\]"):
        run(TINY, tmp_path / "other", renamed, init_from=exported)
    with pytest.raises(ValueError, match="pass one of them"):
        run(TINY, tmp_path / "base", windows, resume=True, init_from=exported)
    with pytest.raises(FileNotFoundError, match="no classes.json"):
        run(TINY, tmp_path / "bare", windows, init_from=tmp_path)


# ----------------------------------------------------------------------------------------------- checkpoints


def test_a_checkpoint_interrupted_mid_write_never_replaces_a_good_one(tmp_path, monkeypatch):
    path = tmp_path / "state.pt"
    good = {"format": 1, "step": 3, "weights": torch.arange(1000.0)}
    save_checkpoint(path, good)
    saved = path.read_bytes()

    def failing_save(obj, handle):
        handle.write(saved[: len(saved) // 2])  # half a file, then the writer dies
        raise OSError("disk full")

    monkeypatch.setattr(training.torch, "save", failing_save)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, {"format": 1, "step": 4, "weights": torch.zeros(1000)})
    monkeypatch.undo()
    assert path.read_bytes() == saved
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.pt"]
    assert torch.equal(load_checkpoint(path)["weights"], good["weights"])


def test_time_limit_and_sigterm_stop_with_a_checkpoint_and_a_model(tmp_path, windows, monkeypatch):
    timed = run(replace(TINY, max_steps=10_000), tmp_path / "timed", windows, max_minutes=1e-4)
    assert timed.stop_reason == "time_limit" and 1 <= timed.step < 10_000
    assert load_checkpoint(tmp_path / "timed" / training.CHECKPOINT_FILE)["step"] == timed.step
    history = json.loads(timed.log_path.read_text())["history"]  # stopped between log entries: still logged
    assert history and history[-1]["step"] == timed.step

    one_step = training._one_step

    def step_then_signal(run_state):
        losses = one_step(run_state)
        if run_state.step == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return losses

    monkeypatch.setattr(training, "_one_step", step_then_signal)
    stopped = run(replace(TINY, max_steps=100), tmp_path / "signal", windows)
    assert stopped.stop_reason == "signal" and stopped.step == 2
    model = load_pretrained(stopped.model_dir)
    assert model.metadata["steps"] == 2 and model.classes == ("a", "b", "c")
    log = json.loads(stopped.log_path.read_text())
    assert log["stop_reason"] == "signal" and log["history"][-1]["step"] == 2
    assert (tmp_path / "signal" / training.CURVE_FILE).is_file()


# ----------------------------------------------------------------------------------------------- pretrained


def test_load_pretrained_names_the_directory_when_files_are_missing_or_corrupt(tmp_path, windows):
    with pytest.raises(FileNotFoundError, match=str(tmp_path)):
        load_pretrained(tmp_path)
    result = run(replace(TINY, max_steps=1), tmp_path / "run", windows)
    (result.model_dir / "classes.json").write_text("{not json")
    with pytest.raises(ValueError, match="corrupt"):
        load_pretrained(result.model_dir)


def test_the_shipped_default_loads_and_samples_every_class():
    assert all((DEFAULT_MODEL_DIR / name).is_file() for name in MODEL_FILES)
    assert (DEFAULT_MODEL_DIR / "MODEL_CARD.md").is_file()
    default = load_default()
    assert not default.model.training and default.metadata["steps"] > 0
    num_classes = len(default.classes)
    assert default.model.config.num_classes == num_classes and default.classes[0] == "everyday"
    ids = torch.arange(num_classes)
    x = sample_classes(default.model, ids, num_inference_steps=3, generator=torch.Generator().manual_seed(0))
    assert x.shape == (num_classes, default.config.window, default.model.config.nfeats)
    assert torch.isfinite(x).all() and x.abs().max() <= 1.0
    assert torch.isfinite(default.normalizer.unnormalize(x)).all()


def test_class_balanced_batches_draw_every_class_alike_and_repeat_by_step():
    from dpa_edge.training.train import TrainConfig, batch_indices

    labels = torch.tensor([0] * 90 + [1] * 8 + [2] * 2)
    config = TrainConfig(batch_size=64, class_balance=True)
    drawn = torch.cat([labels[batch_indices(step, labels, config)] for step in range(200)])
    share = torch.bincount(drawn, minlength=3).double() / len(drawn)
    assert torch.allclose(share, torch.full((3,), 1 / 3, dtype=torch.float64), atol=0.02)
    assert torch.equal(batch_indices(7, labels, config), batch_indices(7, labels, config))
    plain_config = TrainConfig(batch_size=64, class_balance=False)
    plain = torch.cat([labels[batch_indices(step, labels, plain_config)] for step in range(200)])
    assert torch.bincount(plain)[0] / len(plain) > 0.85  # epoch permutations keep the data's proportions


def test_root_velocity_and_preconditioning_reach_the_model_and_its_normaliser(windows):
    config = replace(TINY, num_classes=3, root_velocity=True, precondition=True)
    data = prepare_data(windows, config)
    assert data.normalizer.root_velocity
    kwargs = config.model_kwargs(data.features.shape[-1], 3, data.sigma_data)
    assert kwargs["sigma_data"] == pytest.approx(float(data.features.std()), abs=1e-6)
    assert replace(config, precondition=False).model_kwargs(data.features.shape[-1], 3)["sigma_data"] is None
    with pytest.raises(ValueError, match="`precondition` needs `sigma_data`"):
        config.model_kwargs(data.features.shape[-1], 3)
    with pytest.raises(ValueError, match="`root_velocity` is False but the config's is True"):
        prepare_data(windows, config, replace(data.normalizer, root_velocity=False))
