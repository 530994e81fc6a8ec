"""The simulated hand's network ships with the package (services/hands/weights): the file is the one its
manifest names (sha256), it loads, its training seeds are disjoint from every seed the bench and the
validation evaluate on, the service and the bench take it by default, and it holds its bench figure."""

import hashlib
import json
import os
import subprocess
import sys

import pytest

from common.training import load_model
from services.hands.config import SHIPPED_MODEL, HandsConfig
from services.hands.net import HandKeypointNet
from tests.conftest import ROOT

MANIFEST = SHIPPED_MODEL.with_suffix(".json")


@pytest.mark.unit
def test_the_shipped_model_is_the_one_its_manifest_names_and_loads():
    data = SHIPPED_MODEL.read_bytes()
    manifest = json.loads(MANIFEST.read_text())
    assert manifest["file"] == SHIPPED_MODEL.name and manifest["bytes"] == len(data) < 2_000_000
    assert hashlib.sha256(data).hexdigest() == manifest["sha256"]
    loaded = load_model(SHIPPED_MODEL, HandKeypointNet)
    assert loaded.meta["version"] == manifest["meta"]["version"] and loaded.meta["scene_seeds"] == manifest["meta"]["scene_seeds"]
    assert HandsConfig().model == str(SHIPPED_MODEL)  # the service's default


@pytest.mark.unit
def test_its_training_seeds_are_none_the_bench_or_the_validation_evaluates_on():
    meta = json.loads(MANIFEST.read_text())["meta"]
    spans = [tuple(meta["scene_seeds"])] + ([tuple(meta["held_seeds"])] if meta["held_seeds"] else [])
    for lo, hi in spans:
        assert lo >= 1000, (lo, hi)  # bench/hands.py evaluates on scene seeds 0.. (below 1000)
        assert hi < 2000 or lo > 2005, (lo, hi)  # bench/hands.py --validate: seeds 2000-2005


@pytest.mark.process
def test_the_shipped_model_holds_its_bench_figure():
    # the whole simulated-hand bench (18 held-out demonstrations, ~30 s): rendering and 1-thread inference are deterministic
    out = subprocess.run([sys.executable, "bench/hands.py", "--no-real"], cwd=ROOT, capture_output=True, text=True,
                         timeout=600, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["demos"] == 18 and got["err_cm"] <= 1.5 and got["grasp_step_err"] <= 1.0, got  # the bench's targets
