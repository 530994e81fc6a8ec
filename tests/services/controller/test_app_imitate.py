"""PILQR over the bus: simulator workers as separate processes, the stand-in cost (a test of the loop), the outputs."""

import json
from dataclasses import asdict, replace

import pytest

from common import keys
from common.messages import RobotState, decode
from common.recording.info import info
from common.recording.reader import read


@pytest.mark.process
def test_imitate_lowers_the_stand_in_cost_with_two_workers(procs, tmp_path):
    out = tmp_path / "run"
    r = procs.run_veg("imitate", "--task", "push-straight", "--cost", "stand-in", "--iterations", "2", "--rollouts", "4", "--workers", "2",
                      "--sim-args", "--substeps 48", "--out", str(out), "--no-progress", timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["cost"] == "stand-in" and summary["workers"] == 2
    assert summary["final_cost"] < 0.8 * summary["initial_cost"]
    costs = json.loads((out / "costs.json").read_text())["costs"]
    assert len(costs) == 3 and costs[-1] < costs[0]
    assert (out / "cost.png").stat().st_size > 1000 and (out / "policy.npz").exists()
    assert (out / "paths.png").exists() and (out / "final_rollout.png").exists()
    recorded = list(read(out / "final_rollouts.mcap"))
    states = [decode(x.payload, RobotState, key=x.key) for x in recorded if x.key.endswith("/sim/robot/state")]
    assert {x.key for x in recorded if x.key.endswith("/sim/robot/state")} == {keys.sim_robot_state("robot-0"), keys.sim_robot_state("robot-1")}
    assert len(states) == 4 * 31  # 4 final rollouts: the reset and 30 steps each
    assert any(x.key.endswith("/camera/front/rgbd") for x in recorded)
    assert "STAND-IN" in r.stderr


@pytest.mark.process
def test_bad_imitate_flags_fail_before_work(procs, veg):
    # One real process for the exit status the shell sees; the rest in this process (same main, same argv).
    r = procs.run_veg("imitate", "--task", "juggle")
    assert r.returncode == 2 and "unknown task 'juggle'" in r.stderr and "Traceback" not in r.stderr
    r = veg("imitate", "--task", "juggle")
    assert r.returncode == 2 and "unknown task 'juggle'" in r.stderr
    r = veg("imitate", "--task", "push-straight", "--gripper-schedule", "open*30")
    assert r.returncode == 2 and "no gripper action" in r.stderr
    r = veg("imitate", "--task", "push-straight", "--workers", "0")
    assert r.returncode == 2 and "--workers" in r.stderr
    r = veg("imitate", "--task", "push-straight", "--worker-restarts", "-1")
    assert r.returncode == 2 and "--worker-restarts" in r.stderr
    r = veg("controller", "--task", "push-straight", "--rigs", "Robot")
    assert r.returncode == 2 and "bad rig" in r.stderr
    # learned perception (the default) takes no ground-truth demonstration unless it is named
    r = veg("imitate", "--task", "push-straight")
    assert r.returncode == 2 and "--demo D.npz" in r.stderr and "--demo-groundtruth" in r.stderr and "NAMED ORACLE" in r.stderr, r.stderr
    r = veg("imitate", "--task", "push-straight", "--demo", "d.npz", "--demo-groundtruth")
    assert r.returncode == 2 and "give one of them" in r.stderr, r.stderr
    # the graph cost is the default; its learned perception with a given demonstration needs the detector named
    r = veg("imitate", "--task", "push-straight", "--demo", "d.npz")
    assert r.returncode == 2 and "--objects-model" in r.stderr and "--demo R.mcap" in r.stderr
    r = veg("imitate", "--task", "push-straight", "--demo", "absent.mcap")  # a recording: the run trains and parses, once it exists
    assert r.returncode == 2 and "absent.mcap: no such recording" in r.stderr
    r = veg("controller", "--task", "push-straight", "--demo", "r.mcap")  # the graph services read a demonstration file
    assert r.returncode == 2 and "--demo F.npz" in r.stderr
    r = veg("imitate", "--task", "push-straight", "--perception", "groundtruth", "--demo", "missing.npz")
    assert r.returncode == 2 and "missing.npz: no such file" in r.stderr
    r = veg("imitate", "--task", "push-straight", "--perception", "groundtruth", "--graph-timeout-s", "0")
    assert r.returncode == 2 and "graph_timeout_s" in r.stderr
    r = veg("imitate", "--task", "stack", "--perception", "groundtruth")
    assert r.returncode == 2 and "carries no gripper sequence" in r.stderr and "--gripper-schedule" in r.stderr
    r = veg("controller", "--task", "push-straight", "--perception", "groundtruth")
    assert r.returncode == 2 and "--demo F.npz" in r.stderr


@pytest.mark.unit
def test_imitate_starts_a_graph_service_per_worker_with_the_perception_named():
    from services.controller.run_config import worker_specs
    from services.controller.run_config import RunConfig, WorkersConfig

    w = WorkersConfig(workers=2)
    specs, extra = worker_specs(RunConfig(perception="groundtruth", demo="d.npz", rigs=w.rigs), w)
    assert specs == ["sim@robot-0", "graph@robot-0", "sim@robot-1", "graph@robot-1"]
    assert extra["sim@robot-1"] == ["--perception", "groundtruth"]
    assert extra["graph@robot-0"] == ["--demo", "d.npz", "--perception", "groundtruth", "--camera", "front"]
    specs, extra = worker_specs(RunConfig(demo="d.npz", objects_model="m.pt", rigs=w.rigs), w)  # learned: the default
    assert "objects@robot-0" in specs and extra["sim@robot-0"] == [] and extra["graph@robot-0"][3] == "learned"
    assert not any(x.startswith("descriptors@") for x in specs)  # push: its point edges weigh 0
    specs, extra = worker_specs(RunConfig(task="pour", demo="d.npz", objects_model="m.pt", descriptors_model="dm.pt", rigs=w.rigs), w)
    assert specs == ["sim@robot-0", "objects@robot-0", "descriptors@robot-0", "graph@robot-0",
                     "sim@robot-1", "objects@robot-1", "descriptors@robot-1", "graph@robot-1"]  # pour: point nodes
    assert extra["descriptors@robot-1"] == ["--model", "dm.pt", "--camera", "front"]
    specs, extra = worker_specs(RunConfig(task="pour", demo="d.npz", objects_model="m.pt", descriptors_model="dm.pt", rigs=w.rigs,
                                          n_points=40, point_rigid_threshold=0.03), w)
    assert extra["graph@robot-0"][-6:] == ["--n-points", "40", "--match-max-distance", "inf", "--point-rigid-threshold", "0.03"]
    with pytest.raises(ValueError, match="n_points"):
        RunConfig(task="pour", n_points=0)
    # --edge-weight point=0, the ablation: pour's robot side without point nodes (no descriptors service, no point flags)
    off = RunConfig(task="pour", demo="d.npz", objects_model="m.pt", descriptors_model="dm.pt", rigs=w.rigs, edge_weight="point=0")
    specs, extra = worker_specs(off, w)
    assert off.edge_weights().point == 0 and off.edge_weights().object == RunConfig(task="pour").edge_weights().object > 0
    assert specs == ["sim@robot-0", "objects@robot-0", "graph@robot-0", "sim@robot-1", "objects@robot-1", "graph@robot-1"]
    assert "--n-points" not in extra["graph@robot-0"]
    assert RunConfig(task="pour", edge_weight="hand=0, point=2").edge_weights() == replace(
        RunConfig(task="pour").edge_weights(), hand=0.0, point=2.0)
    for bad in ("point=-0.5", "points=1", "hand", "hand=x", "object=0,hand=0,point=0"):
        with pytest.raises(ValueError, match="edge_weight"):
            RunConfig(task="pour", edge_weight=bad)
    specs, _ = worker_specs(RunConfig(cost="stand-in", rigs=w.rigs), w)
    assert specs == ["sim@robot-0", "sim@robot-1"]


@pytest.mark.process
def test_imitate_learns_from_the_graph_with_groundtruth_perception(procs, tmp_path):
    """The default cost over real processes (sim + graph per worker), a named oracle's perception:
    the summary says what the issue asks, and the final rollouts' recording names the perception."""
    out = tmp_path / "run"
    r = procs.run_veg("imitate", "--task", "push-straight", "--perception", "groundtruth", "--iterations", "1", "--rollouts", "2",
                      "--workers", "1", "--sim-args", "--substeps 48", "--out", str(out), "--no-progress", timeout=400)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["cost"] == "graph" and s["perception"] == "groundtruth" and s["task"] == "push-straight" and s["iterations"] == 1
    assert isinstance(s["success"], bool) and s["final_cost"] > 0 and s["wall_s"] > s["stage_s"]["demo"] > 0
    assert {"demo", "sim", "graph_wait", "rollouts", "update", "evaluate", "final"} <= set(s["stage_s"])
    assert s["step_ms"]["chain_ms"]["n"] >= 6 * 31 and s["step_ms"]["graph_ms"]["median"] < s["step_ms"]["chain_ms"]["median"]
    # exploration and yaw as the in-process harness has them (the one loop's settings): inside the clamp, yaw cloned
    from common.tasks import get_task
    from services.controller.config import ImitationSettings
    scale = ImitationSettings.for_task("push-straight").init_var_scale
    assert s["init_var"] == pytest.approx([scale * v for v in get_task("push-straight").exploration_var()]) and s["settings"]["yaw"] == "clone"
    # every setting the loop used, as --help prints them (push-straight's are the defaults), and the run's own config
    assert s["settings"] == {**asdict(ImitationSettings.for_task("push-straight")), "iterations": 1, "rollouts": 2}
    assert s["run"]["task"] == "push-straight" and s["run"]["perception"] == "groundtruth"
    assert (out / "imitation_demo.npz").exists() and "cost: GRAPH" in r.stderr and "NAMED ORACLE" in r.stderr
    inf = info(out / "final_rollouts.mcap")
    meta = inf.metadata
    assert meta["veg.perception"] == {"perception": "groundtruth", "oracle": "true"} and meta["veg.imitate"]["perception"] == "groundtruth"
    # subscribed one episode before the final rollouts only (not all run long): still every state of the 2 final rollouts
    counts = {c.key: c.count for c in inf.channels}
    assert counts.get("veg/robot-0/graph/state", 0) >= 2 * 31 and counts.get("veg/robot-0/sim/robot/state", 0) >= 2 * 31, counts
    # veg eval: the kept policy run noise-free again, from the run's summary, judged by the simulator's check as the run judged it
    r = procs.run_veg("eval", str(out / "policy.npz"), "--sim-args", "--substeps 48", timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    ev = json.loads((out / "eval.json").read_text())
    assert ev["success"] == s["success"] and ev["failed"] == s["failed"] and ev["seed"] == 0 and ev["perception"] == "groundtruth"
    assert ev["cost"] == pytest.approx(s["final_cost"], rel=1e-3), (ev["cost"], s["final_cost"])
    assert "veg eval: push-straight seed 0: the policy" in r.stdout
    bad = procs.run_veg("eval", str(tmp_path / "none.npz"), timeout=60)
    assert bad.returncode == 2 and "no such policy file" in bad.stderr


@pytest.mark.process
def test_a_second_imitate_on_the_same_rigs_is_refused_before_work(procs, tmp_path):
    """Two runs on one bus with the same rig names would reset and step each other's simulators
    (seen: a run died on the other's messages): the second is refused, naming what holds the rig."""
    from tests.conftest import wait_for

    sim = procs.veg("sim", "--rig", "robot-0")
    seen = []

    def up() -> bool:
        r = procs.run_veg("list", timeout=30)
        seen.append(r.stdout)
        return "robot-0" in r.stdout and "sim" in r.stdout

    assert wait_for(up, timeout=60, every=0.5), seen[-1:]
    out = tmp_path / "run"
    r = procs.run_veg("imitate", "--task", "push-straight", "--cost", "stand-in", "--workers", "1", "--iterations", "1",
                      "--out", str(out), "--no-progress", timeout=120)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "sim@robot-0" in r.stderr and "VEG_BUS_PORT" in r.stderr and "Traceback" not in r.stderr
    assert not (out / "summary.json").exists()  # nothing was run
    assert sim.poll() is None  # and the other run's simulator was left alone


@pytest.mark.unit
def test_rigs_in_use_names_only_the_rigs_of_this_run():
    from common.keys import AliveToken
    from services.controller.run_config import rigs_in_use

    alive = [AliveToken.parse("veg/robot-0/@alive/sim/vm-1"), AliveToken.parse("veg/robot-7/@alive/graph/vm-2"),
             AliveToken.parse("veg/robot/@alive/controller/vm-3")]
    assert rigs_in_use(alive, ("robot-1", "robot-2")) is None
    msg = rigs_in_use(alive, ("robot-0", "robot-1"))
    assert msg is not None and "sim@robot-0 (vm-1)" in msg and "robot-7" not in msg


@pytest.mark.process
def test_a_12_s_pause_of_every_graph_service_during_the_mean_execution_is_waited_out_and_on_record(procs, tmp_path):
    """Seen: with a service SIGSTOPped past the 10 s lease during the noise-free mean execution, the run
    aborted after ~7 s (three tries on the first worker, no wait). Here both workers' graph services stop
    for 12 s as the first mean execution starts: the run waits, goes round the workers, completes, and
    ``summary.json`` lists every redone mean execution."""
    import os
    import re
    import signal
    import threading
    import time

    out = tmp_path / "run"
    p = procs.veg("imitate", "--task", "push-straight", "--perception", "groundtruth", "--iterations", "1", "--rollouts", "2",
                  "--workers", "2", "--sim-args", "--substeps 48", "--graph-timeout-s", "1", "--out", str(out), "--no-progress")
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(p.stdout), daemon=True).start()
    deadline = time.monotonic() + 300
    while not any("cost: GRAPH" in x for x in lines) and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.05)
    pids = [int(m.group(1)) for x in list(lines) if (m := re.search(r"started graph@robot-\d \(pid (\d+)\)", x))]
    assert len(pids) == 2, "".join(lines)[-3000:]
    for pid in pids:
        os.kill(pid, signal.SIGSTOP)
    time.sleep(12.0)
    for pid in pids:
        try:
            os.kill(pid, signal.SIGCONT)
        except ProcessLookupError:
            raise AssertionError("".join(lines)[-6000:]) from None
    assert p.wait(timeout=400) == 0, "".join(lines)[-4000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "done" and isinstance(s["success"], bool)
    redone = [f for f in s["faults"] if f["kind"] == "mean_execution_redone"]
    assert len(redone) >= 3 and {f["iteration"] for f in redone} == {0} and {f["rig"] for f in redone} == {"robot-0", "robot-1"}, s["faults"]
    assert s["fault_counts"]["mean_execution_redone"] == len(redone)
    assert any("redone on the next live worker" in x for x in lines)
