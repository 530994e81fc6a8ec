from dataclasses import dataclass

import pytest
import torch

from common import training
from common.training import ModelFileError, load_model, save_model


@dataclass
class TinySettings:
    inputs: int = 3
    hidden: int = 8


class Tiny(torch.nn.Module):
    def __init__(self, s: TinySettings):
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(s.inputs, s.hidden), torch.nn.ReLU(), torch.nn.Linear(s.hidden, 1))

    def forward(self, x):
        return self.net(x)


class Other(Tiny):
    pass


def _data():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(256, 3, generator=g)
    return x, (x @ torch.tensor([1.0, -2.0, 0.5]) + 0.3).unsqueeze(1)


def _loss(model, batch):
    x, y = batch
    return torch.nn.functional.mse_loss(model(x), y)


@pytest.mark.train
def test_a_tiny_training_run_lowers_the_loss():
    torch.manual_seed(0)
    x, y = _data()
    stats = training.train(Tiny(TinySettings()), _loss, lambda step: (x, y), 150, lr=1e-2, progress=False)
    first, last = stats.first_last()
    assert stats.steps == 150 and len(stats.losses) == 150 and stats.seconds > 0
    assert last < 0.1 * first


@pytest.mark.train
def test_model_file_round_trip_keeps_settings_stats_and_outputs(tmp_path):
    torch.manual_seed(0)
    m = Tiny(TinySettings(hidden=5))
    x, y = _data()
    stats = training.train(m, _loss, lambda s: (x, y), 5, progress=False)
    path = save_model(tmp_path / "m.pt", m, TinySettings(hidden=5), stats, {"names": ["a", "b"]})
    got = load_model(path, Tiny)
    assert got.settings == TinySettings(hidden=5) and got.meta == {"names": ["a", "b"]}
    assert got.stats.steps == 5 and got.stats.losses == stats.losses
    with torch.no_grad():
        assert torch.equal(got.model(x), m(x))


@pytest.mark.unit
def test_damaged_foreign_or_mismatched_model_files_give_clear_errors(tmp_path):
    path = save_model(tmp_path / "m.pt", Tiny(TinySettings()), TinySettings())
    data = path.read_bytes()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match=r"cut\.pt: not a readable model file"):
        load_model(cut)
    flipped = bytearray(data)
    flipped[len(data) // 3: len(data) // 3 + 64] = b"\xff" * 64
    bad = tmp_path / "bad.pt"
    bad.write_bytes(bytes(flipped))
    with pytest.raises(ModelFileError, match="bad.pt"):
        load_model(bad)
    junk = tmp_path / "junk.pt"
    junk.write_text("hello")
    with pytest.raises(ModelFileError, match="not a readable model file"):
        load_model(junk)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(ModelFileError, match="not a veg model file"):
        load_model(foreign)
    old = tmp_path / "old.pt"
    blob = torch.load(path, weights_only=True)
    torch.save({**blob, "version": 99}, old)
    with pytest.raises(ModelFileError, match="format version 99"):
        load_model(old)
    with pytest.raises(ModelFileError, match="expected .*Other"):
        load_model(path, Other)
    wrong = tmp_path / "wrong.pt"
    torch.save({**blob, "settings": {**blob["settings"], "hidden": 4}}, wrong)
    with pytest.raises(ModelFileError, match="weights do not fit"):
        load_model(wrong)
    with pytest.raises(ModelFileError, match="no such model file"):
        load_model(tmp_path / "missing.pt")


@pytest.mark.unit
def test_device_choice():
    assert training.choose_device() == "cpu"
    with pytest.raises(ValueError, match="device 'gpu'"):
        training.choose_device("gpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA GPU"):
            training.choose_device("cuda")
        assert training.choose_device("auto") == "cpu"
