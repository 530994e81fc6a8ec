"""The objects service's commands that ``veg imitate`` runs in their own processes (services/controller/prepare.py
reads each one's last stdout line as JSON): ``veg train objects --for-demo`` and ``veg objects locate``."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from services.objects import train

VARIATION = {"robot_gripper": "closed", "robot_yaw": -0.17}  # a robot scene as a run sets it up (ImitationDemo.robot_variation)


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    from services.controller.oracle import record_groundtruth

    demo = record_groundtruth("push-straight", 0, align=False)
    return demo, demo.save(tmp_path_factory.mktemp("demo") / "demo.npz")


@pytest.fixture(scope="module")
def for_demo(demo_file, tmp_path_factory):
    """``veg train objects --for-demo`` with a small step count: (model path, stdout lines)."""
    out = tmp_path_factory.mktemp("model") / "run.pt"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = train.main(["--for-demo", str(demo_file[1]), "--robot-seed", "0", "--robot-variation", json.dumps(VARIATION),
                           "--out", str(out), "--steps", "100", "--batch", "8", "--no-progress"])
    assert code == 0, buf.getvalue()
    return out, buf.getvalue().strip().splitlines()


@pytest.mark.train
def test_train_for_a_demonstration_writes_the_model_and_says_so_as_json(for_demo, demo_file):
    from common import training

    path, lines = for_demo
    got = json.loads(lines[-1])
    assert got["out"] == str(path) and path.is_file()
    assert sorted(got["names"]) == sorted(demo_file[0].plan.names)  # named by where the demonstration has them
    assert got["steps"] == 100 and got["seconds"] > 0
    assert list(training.load_model(path).meta["names"]) == got["names"]


@pytest.mark.process
@pytest.mark.train
def test_locate_prints_where_the_model_sees_the_tasks_objects(for_demo, procs):
    from services.sim.api import SimNode

    p = procs.run_veg("objects", "locate", "--model", str(for_demo[0]), "--task", "push-straight", "--seed", "0",
                      "--variation", json.dumps(VARIATION), "--camera", "front", timeout=120)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    start = out["start"]
    with SimNode() as sim:
        arm = sim.reset("push-straight", 0, VARIATION, rig="robot")
        truth = {n: pose[:3] for n, pose in sim.object_poses().items()}
    assert np.allclose(out["grip"], arm.ee_position, atol=1e-6), out["grip"]  # the arm's own reading, for retiming
    assert set(start) == {"yellow_octagon", "purple_ring"}, start
    for name, xyz in start.items():  # the model's centroid, not the simulator's pose: near it on the table
        assert len(xyz) == 3 and np.linalg.norm(np.asarray(xyz)[:2] - truth[name][:2]) < 0.02, (name, xyz, truth[name])


@pytest.mark.train
def test_locate_with_a_model_of_other_objects_exits_1_saying_so(for_demo, veg):
    got = veg("objects", "locate", "--model", str(for_demo[0]), "--task", "pour", "--seed", "0")
    assert got.returncode == 1
    assert "are not objects of task pour's robot scene" in got.stderr and "purple_ring" in got.stderr


@pytest.mark.unit
@pytest.mark.parametrize("argv,text", [
    ([], "--model"),
    (["--model", "nothere.pt", "--task", "push-straight", "--seed", "0"], "--model nothere.pt: no such file"),
    (["--model", "M", "--task", "fly", "--seed", "0"], "invalid choice: 'fly'"),
    (["--model", "M", "--task", "stack", "--seed", "-1"], "--seed -1"),
    (["--model", "M", "--task", "stack", "--seed", "0", "--variation", "{bad"], "--variation: not JSON"),
    (["--model", "M", "--task", "stack", "--seed", "0", "--variation", "[1]"], "expected a JSON object"),
    (["--model", "M", "--task", "stack", "--seed", "0", "--variation", '{"clutterr": 1}'], "unknown field 'clutterr'"),
    (["--model", "M", "--task", "stack", "--seed", "0", "--camera", "top"], "invalid choice: 'top'"),
])
def test_locate_rejects_bad_flags_before_work(argv, text, veg, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "M").write_bytes(b"")  # a model file that exists (nothing reads it: the flags fail first)
    got = veg("objects", "locate", *argv)
    assert got.returncode == 2 and text in got.stderr, got.stderr
    assert got.stdout == ""


@pytest.mark.unit
def test_veg_objects_without_locate_is_still_the_service(veg):
    got = veg("objects", "--help")
    assert got.returncode == 0 and "--model" in got.stdout and "veg/<rig>/objects" in got.stdout


@pytest.mark.unit
@pytest.mark.parametrize("argv,text", [
    (["--for-demo", "D.npz", "--out", "m.pt"], "--for-demo needs --robot-seed"),
    (["--for-demo", "D.npz", "--robot-seed", "-2", "--out", "m.pt"], "--for-demo needs --robot-seed"),
    (["--for-demo", "nothere.npz", "--robot-seed", "0", "--out", "m.pt"], "nothere.npz: no such file"),
    (["--for-demo", "D.npz", "--robot-seed", "0", "--out", "m.pt"], "not a "),  # D.npz is no demonstration graph
    (["--for-demo", "D.npz", "--robot-seed", "0", "--robot-variation", "{", "--out", "m.pt"], "--robot-variation: not JSON"),
    (["--for-demo", "D.npz", "--robot-seed", "0", "--demo-variation", '{"blok": "x"}', "--out", "m.pt"], "unknown field 'blok'"),
    (["--for-demo", "D.npz", "--robot-seed", "0", "--names", "a", "b", "--out", "m.pt"], "leave --names out"),
    (["--for-demo", "D.npz", "--sim", "stack", "--robot-seed", "0"], "give either"),
    (["--sim", "stack", "--robot-seed", "0"], "go with --for-demo"),
])
def test_train_for_demo_rejects_bad_flags_before_work(argv, text, veg, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "D.npz").write_bytes(b"not an npz")
    got = veg("train", "objects", *argv)
    assert got.returncode == 2 and text in got.stderr, got.stderr
    assert not (tmp_path / "m.pt").exists()
