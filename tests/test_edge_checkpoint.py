import os
import sys
import types
from pathlib import Path

import pytest
import torch

from dpa_edge.model.checkpoint import (
    infer_edge_config,
    load_edge_checkpoint,
    load_model_with_normalizer,
    save_model_with_normalizer,
)
from dpa_edge.model.network import DanceDecoder
from dpa_edge.model.representation import MinMaxNormalizer

TINY = dict(nfeats=13, seq_len=20, latent_dim=32, ff_size=48, num_layers=3, num_heads=4, dropout=0.0)
KEY_LIST = Path(__file__).parent / "data" / "edge_state_dict_keys.txt"


def _scaler_init(self, data):
    """EDGE's own torch port of sklearn's MinMaxScaler, fitted: the attributes it pickles."""
    self.feature_range, self.copy, self.clip = (-1, 1), True, True
    self.data_min_, self.data_max_ = data.min(0).values, data.max(0).values
    self.data_range_ = self.data_max_ - self.data_min_
    self.scale_ = 2.0 / self.data_range_
    self.min_ = -1 - self.data_min_ * self.scale_
    self.n_samples_seen_ = data.shape[0]


def _normalizer_init(self, data):
    self.scaler = sys.modules["dataset.scaler"].MinMaxScaler(data)


@pytest.fixture
def edge_classes(monkeypatch):
    """Fake EDGE modules so that pickle records `dataset.preprocess.Normalizer` and `dataset.scaler.MinMaxScaler`."""
    scaler = type("MinMaxScaler", (), {"__module__": "dataset.scaler", "__init__": _scaler_init})
    normalizer = type("Normalizer", (), {"__module__": "dataset.preprocess", "__init__": _normalizer_init})
    modules = {name: types.ModuleType(name) for name in ("dataset", "dataset.preprocess", "dataset.scaler")}
    modules["dataset.scaler"].MinMaxScaler = scaler
    modules["dataset.preprocess"].Normalizer = normalizer
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)
    yield types.SimpleNamespace(Normalizer=normalizer, MinMaxScaler=scaler, forget=lambda: _forget(monkeypatch))


def _forget(monkeypatch):
    """Remove the fake EDGE modules: the loader must not need EDGE's code."""
    for name in ("dataset", "dataset.preprocess", "dataset.scaler"):
        monkeypatch.delitem(sys.modules, name)


def _write_edge_checkpoint(path, modules, ema=None, model=None, normalizer=None, drop=()):
    torch.manual_seed(0)
    ema = ema or DanceDecoder(**TINY, cond_feature_dim=35)
    model = model or DanceDecoder(**TINY, cond_feature_dim=35)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    model(torch.zeros(1, 20, 13), torch.tensor([3]), torch.zeros(1, 20, 35)).sum().backward()
    optimizer.step()
    state = {k: v for k, v in ema.state_dict().items() if k not in drop}
    data = torch.randn(50, 13, generator=torch.Generator().manual_seed(1))
    checkpoint = {
        "ema_state_dict": state,
        "model_state_dict": model.state_dict(),
        "optimizer_state_dict": optimizer.state_dict(),
        "normalizer": normalizer if normalizer is not None else modules.Normalizer(data),
    }
    torch.save(checkpoint, path)
    modules.forget()
    return ema.eval(), model.eval(), data


def _inputs():
    generator = torch.Generator().manual_seed(2)
    return (
        torch.randn(2, 20, 13, generator=generator),
        torch.tensor([10, 900]),
        torch.randn(2, 20, 35, generator=generator),
    )


def test_tiny_state_dict_has_edge_key_names():
    edge = [line.split(" ")[0] for line in KEY_LIST.read_text().splitlines()[1:]]
    ours = list(DanceDecoder(**TINY, cond_feature_dim=35).state_dict())
    edge_first_layers = [k for k in edge if not k.startswith("seqTransDecoder.stack.") or int(k.split(".")[2]) < 3]
    assert ours == edge_first_layers


def test_edge_checkpoint_loads_strictly(tmp_path, edge_classes):
    path = tmp_path / "checkpoint.pt"
    ema, trained, data = _write_edge_checkpoint(path, edge_classes)
    model, normalizer = load_edge_checkpoint(path, num_heads=4)
    assert not model.training and model.config.num_layers == 3 and model.config.cond_feature_dim == 35
    x, t, cond = _inputs()
    torch.testing.assert_close(model(x, t, cond), ema(x, t, cond), rtol=0, atol=0)
    raw, _ = load_edge_checkpoint(path, which="model", num_heads=4)
    torch.testing.assert_close(raw(x, t, cond), trained(x, t, cond), rtol=0, atol=0)
    # EDGE's normaliser semantics carried over
    scaler = types.SimpleNamespace()
    _scaler_init(scaler, data)
    torch.testing.assert_close(normalizer.scale, scaler.scale_)
    torch.testing.assert_close(normalizer.offset, scaler.min_)
    batch = data.reshape(5, 10, 13)
    torch.testing.assert_close(normalizer.normalize(batch), (batch * scaler.scale_ + scaler.min_).clamp(-1, 1))
    torch.testing.assert_close(normalizer.unnormalize(normalizer.normalize(batch)), batch, atol=1e-5, rtol=1e-5)


def test_config_inference():
    config = infer_edge_config(DanceDecoder(**TINY, cond_feature_dim=35).state_dict(), num_heads=4)
    assert config == {**TINY, "dropout": 0.1, "cond_feature_dim": 35, "num_classes": None}


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_malicious_pickle_is_refused(tmp_path, edge_classes):
    path, marker = tmp_path / "checkpoint.pt", tmp_path / "pwned"
    _write_edge_checkpoint(path, edge_classes, normalizer=_Evil(marker))
    with pytest.raises(ValueError, match=r"refusing to load .*checkpoint\.pt: it pickles `(posix|nt|os)\.system`"):
        load_edge_checkpoint(path)
    assert not marker.exists()


def test_other_classes_are_refused(tmp_path):
    path = tmp_path / "checkpoint.pt"
    torch.save({"ema_state_dict": {}, "model_state_dict": {}, "normalizer": types.SimpleNamespace(a=1)}, path)
    with pytest.raises(ValueError, match=r"it pickles `types\.SimpleNamespace`"):
        load_edge_checkpoint(path)


def test_wrong_kind_of_file(tmp_path, edge_classes):
    text = tmp_path / "notes.txt"
    text.write_text("not a checkpoint")
    with pytest.raises(ValueError, match="is not a torch checkpoint file"):
        load_edge_checkpoint(text)
    tensor = tmp_path / "tensor.pt"
    torch.save({"weights": torch.zeros(3)}, tensor)
    with pytest.raises(
        ValueError, match=r"is not an EDGE checkpoint: expected keys .*'ema_state_dict'.* got \['weights'\]"
    ):
        load_edge_checkpoint(tensor)
    with pytest.raises(FileNotFoundError):
        load_edge_checkpoint(tmp_path / "absent.pt")
    with pytest.raises(ValueError, match="`which` must be one of"):
        load_edge_checkpoint(tensor, which="best")


def test_missing_key_is_named(tmp_path, edge_classes):
    path = tmp_path / "checkpoint.pt"
    _write_edge_checkpoint(path, edge_classes, drop=("seqTransDecoder.stack.1.film2.block.1.bias",))
    with pytest.raises(ValueError, match=r"missing keys `seqTransDecoder\.stack\.1\.film2\.block\.1\.bias`"):
        load_edge_checkpoint(path)


def test_missing_size_key_is_named(tmp_path, edge_classes):
    path = tmp_path / "checkpoint.pt"
    _write_edge_checkpoint(path, edge_classes, drop=("input_projection.weight",))
    with pytest.raises(ValueError, match=r"missing key `input_projection\.weight`"):
        load_edge_checkpoint(path)


def test_wrong_sizes_are_named(tmp_path, edge_classes):
    ema = DanceDecoder(**TINY, cond_feature_dim=35)
    with torch.no_grad():
        ema.seqTransDecoder.stack[2].linear1 = torch.nn.Linear(32, 40)
    path = tmp_path / "checkpoint.pt"
    _write_edge_checkpoint(path, edge_classes, ema=ema)
    with pytest.raises(
        ValueError,
        match=r"wrong sizes: `seqTransDecoder\.stack\.2\.linear1\.weight` shape \(40, 32\), expected \(48, 32\)",
    ):
        load_edge_checkpoint(path)


def test_normalizer_of_wrong_width(tmp_path, edge_classes):
    path = tmp_path / "checkpoint.pt"
    bad = edge_classes.Normalizer(torch.randn(10, 12))
    _write_edge_checkpoint(path, edge_classes, normalizer=bad)
    with pytest.raises(ValueError, match="the normaliser has 12 channels but the model 13 features"):
        load_edge_checkpoint(path)


def test_wrong_head_count_is_refused(tmp_path, edge_classes):
    path = tmp_path / "checkpoint.pt"
    _write_edge_checkpoint(path, edge_classes)
    with pytest.raises(ValueError, match="divisible by `num_heads`=5"):
        load_edge_checkpoint(path, num_heads=5)


def test_model_and_normalizer_directory_round_trip(tmp_path):
    torch.manual_seed(0)
    model = DanceDecoder(**TINY, cond_feature_dim=None, num_classes=3).eval()
    normalizer = MinMaxNormalizer.fit(torch.randn(4, 20, 13, generator=torch.Generator().manual_seed(0)))
    save_model_with_normalizer(model, normalizer, tmp_path / "run")
    loaded, loaded_normalizer = load_model_with_normalizer(tmp_path / "run")
    x, t, _ = _inputs()
    ids = torch.tensor([2, 0])
    torch.testing.assert_close(loaded(x, t, ids), model(x, t, ids), rtol=0, atol=0)
    torch.testing.assert_close(loaded_normalizer.normalize(x), normalizer.normalize(x), rtol=0, atol=0)
    save_model_with_normalizer(model, None, tmp_path / "bare")
    assert load_model_with_normalizer(tmp_path / "bare")[1] is None
    with pytest.raises(ValueError, match="`normalizer` has 13 channels, the model 12 features"):
        save_model_with_normalizer(DanceDecoder(**{**TINY, "nfeats": 12}), normalizer, tmp_path / "bad")
