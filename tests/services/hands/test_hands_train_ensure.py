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
