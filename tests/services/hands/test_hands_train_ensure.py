"""The model file when none is there (``ensure_model``, what the demonstration's learned parse calls),
held-object renders and the fine-tune's record of its parent (tiny runs: the bench measures accuracy)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from common.training import load_model
from services.hands import train as hands_train
from services.hands.data import generate_held
from services.hands.net import HandKeypointNet
from services.sim.hand import MAX_APERTURE
from tests.helpers.demo_recording import stack_recording  # noqa: F401 - the session fixture

TINY = dict(scenes=1, poses=3, demos=0, held_demos=0, steps=3, batch=2)


@pytest.mark.train
def test_a_missing_model_file_is_trained_and_an_existing_one_is_not(tmp_path, monkeypatch):
    path = tmp_path / "models" / "hands.pt"
    assert hands_train.ensure_model(path, progress=False, **TINY) == path
    loaded = load_model(path, HandKeypointNet)
    assert loaded.stats.steps == 3 and loaded.meta["version"] == hands_train.MODEL_VERSION and loaded.meta["parent"] is None
    before = path.read_bytes()

    def no_training(*a, **k):
        raise AssertionError("trained although the model file is there")

    monkeypatch.setattr(hands_train, "train_model", no_training)
    assert hands_train.ensure_model(path, progress=False, **TINY) == path
    assert path.read_bytes() == before


@pytest.mark.train
def test_held_renders_show_each_closing_frame_from_several_cameras_and_a_fine_tune_names_its_parent(tmp_path):
    held = generate_held(1, 3000, views=2, tasks=("stack",))
    ap = np.linalg.norm(held.xyz[:, 1] - held.xyz[:, 2], axis=1)
    closed = ap < MAX_APERTURE - 0.003
    assert closed.sum() >= 2 * 10 and closed.sum() % 2 == 0  # stack holds the block for most of its 31 frames, 2 views each
    assert len({tuple(np.round(T[:3, 3], 4)) for T in held.T}) > len(held) // 2  # the camera moves between views
    assert not held.visible[closed, 1].all()  # the block hides the thumb in some of them
    parent = hands_train.ensure_model(tmp_path / "parent.pt", progress=False, **TINY)
    child, _, meta = hands_train.train_model(tmp_path / "child.pt", progress=False, init=parent, held_data=held,
                                             **{**TINY, "held_demos": 1, "held_seed": 3000})
    import hashlib

    assert meta["parent"]["file"] == str(parent)
    assert meta["parent"]["sha256"] == hashlib.sha256(Path(parent).read_bytes()).hexdigest()
    assert meta["held_frames"] == len(held) and meta["held_seeds"] == [3000, 3000]
    assert load_model(child, HandKeypointNet).settings == load_model(parent, HandKeypointNet).settings


@pytest.mark.unit
@pytest.mark.slow
def test_veg_demo_parse_trains_the_default_hands_model_only_when_missing(stack_recording, tmp_path, monkeypatch):
    from services.graph import parse

    monkeypatch.chdir(tmp_path)
    for f in ("objects.pt", "descriptors.pt"):
        Path(f).write_bytes(b"stand-in")  # the check wants the files; the services are never started here
    asked = []

    class Stop(RuntimeError):
        pass

    def ensure(path, *a, **k):
        asked.append(Path(path))
        raise Stop("stop before the services")

    monkeypatch.setattr(hands_train, "ensure_model", ensure)
    monkeypatch.setattr(parse, "parse_learned", lambda *a, **k: pytest.fail("parsed without ensuring the hands model"))
    argv = [str(stack_recording), "--out", "g.npz", "--objects-model", "objects.pt", "--descriptors-model", "descriptors.pt"]
    assert parse.main(argv) == 1  # the default models/hands.pt is not there: ensure_model is asked for it
    assert asked == [Path("models/hands.pt")]
    with pytest.raises(SystemExit) as e:  # a named file that is not there stays a bad argument
        parse.main(argv + ["--hands-model", "elsewhere.pt"])
    assert e.value.code == 2 and asked == [Path("models/hands.pt")]
