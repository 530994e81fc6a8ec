"""The TCN baseline for real, on a tiny budget: ``veg train tcn`` makes a model from simulated videos,
``veg imitate --cost tcn`` runs with a tcn service per worker (its own process), PILQR on the TCN cost of
the robot's state and the embedding, nothing cloned from the demonstration; bad models exit 2."""

import json

import numpy as np
import pytest

pytestmark = [pytest.mark.process, pytest.mark.train]


def test_train_a_tiny_tcn_and_imitate_with_its_cost(procs, tmp_path):
    model = tmp_path / "tcn.pt"
    r = procs.run_veg("train", "tcn", "--task", "push-straight", "--demos", "1", "--robots", "1", "--steps", "20", "--out", str(model),
                      "--no-progress", timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.splitlines()[-1])
    assert got["model"] == str(model) and got["steps"] == 20 and 0 <= got["triplet_accuracy"] <= 1
    out = tmp_path / "run"
    r = procs.run_veg("imitate", "--task", "push-straight", "--cost", "tcn", "--tcn-model", str(model), "--record-demo", "--seed", "5",
                      "--objects-steps", "120", "--iterations", "1", "--rollouts", "2", "--workers", "1", "--out", str(out),
                      "--cache", str(tmp_path / "cache"), "--no-progress", timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["cost"] == "tcn" and s["run"]["tcn_model"] == str(model) and isinstance(s["success"], bool)
    assert (s["settings"]["select"], s["settings"]["yaw"], s["settings"]["path"]) == ("cost", "learn", "hold")
    assert s["gripper_schedule"] is None and {"tcn_targets", "rollouts"} <= set(s["stage_s"])
    with np.load(out / "tcn_targets.npz") as f:
        w = f["w"]
    assert w.shape == (get_T(), 32) and np.allclose(np.linalg.norm(w, axis=1), 1, atol=1e-4)
    mean = [h["mean_execution_cost"] for h in s["history"]]
    assert len(mean) == 2 and all(np.isfinite(mean)) and min(mean) >= 0.001 * np.sqrt(1e-5) * get_T()
    assert s["step_ms"]["infer_ms"]["median"] > 0  # the objects and the tcn services' own time per frame
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"nope")
    r = procs.run_veg("tcn", "--model", str(bad), timeout=60)
    assert r.returncode == 2 and "bad.pt: not a readable model file" in r.stderr


def get_T() -> int:
    from common.tasks import get_task

    return get_task("push-straight").episode_length
