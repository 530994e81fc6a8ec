"""``veg imitate`` under faults, the way they were seen: a worker SIGKILLed mid-run while garbage
frames arrive at 5 Hz on a camera key; a fake simulator answering NaN states."""

import json
import os
import re
import signal
import threading
import time

import numpy as np
import pytest

from common import keys
from common.messages import RGBDFrame, ResetRequest, RobotState, StepRequest, encode
from common.preview import first_episode_frames, read_frames
from common.recording.reader import read
from common.recording.sink import McapSink
from tests.conftest import wait_for
from tests.helpers.publish_frames import frame


def _lines(proc) -> list[str]:
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
    return lines


@pytest.mark.process
def test_imitate_goes_on_without_a_killed_worker_and_skips_garbage_frames(procs, bus, tmp_path):
    out = tmp_path / "run"
    # 2 iterations: the kill falls in the first, the run goes on through the second and the final rollouts
    p = procs.veg("imitate", "--task", "push-straight", "--cost", "stand-in", "--iterations", "2", "--rollouts", "4", "--workers", "2",
                  "--sim-args", "--substeps 48", "--out", str(out), "--no-progress")
    lines = _lines(p)
    stop = threading.Event()
    garbage = bus.publisher(keys.camera_rgbd("robot-0", "front"), None, reliable=True)

    def inject():
        while not stop.wait(0.2):
            garbage.put_raw(b"\x93garbage" * 8, RGBDFrame.encoding())

    steps = []  # robot-1's step counter, from its own state stream
    bus.subscribe(keys.sim_robot_state("robot-1"), RobotState, lambda s: steps.append(s.t), mode="reliable")
    threading.Thread(target=inject, daemon=True).start()
    try:
        assert wait_for(lambda: any("STAND-IN" in x for x in lines), timeout=120), "".join(lines)
        pid = int(next(re.search(r"started sim@robot-1 \(pid (\d+)\)", x).group(1) for x in lines if "started sim@robot-1" in x))
        # inside the first iteration's rollouts: robot-1 is a few steps into one (was: a 1 s sleep, which
        # under load could also fall before the rollouts began)
        assert wait_for(lambda: steps and steps[-1] >= 3, timeout=120), "".join(lines)
        killed = time.time()
        os.kill(pid, signal.SIGKILL)
        assert p.wait(timeout=300) == 0, "".join(lines)[-4000:]
    finally:
        stop.set()
    text = "".join(lines)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "done" and summary["iterations"] == 2
    lost = [e for e in summary["worker_events"] if e["event"] == "lost"]
    assert [e["rig"] for e in lost] == ["robot-1"] and lost[0]["time"] - killed < 1.0  # learnt of it within a second
    assert "simulator worker robot-1 lost" in text and "redoing its rollout" in text
    assert "Traceback" not in text and "robot-0 lost" not in text
    assert (out / "final_rollout.png").exists() and (out / "paths.png").exists()
    states = [x for x in read(out / "final_rollouts.mcap") if x.key.endswith("/sim/robot/state")]
    assert len(states) == 4 * 31  # every final rollout complete


@pytest.mark.unit
def test_reading_frames_counts_and_skips_undecodable_records(tmp_path):
    key, ep = keys.camera_rgbd("robot-0", "front"), keys.sim_episode("robot-0")
    path = tmp_path / "g.mcap"
    with McapSink(path) as sink:
        sink.write(ep, b"reset", "application/msgpack;veg.Episode/1", 1)
        for i in range(6):
            sink.write(key, b"\x93garbage", RGBDFrame.encoding(), 2 + 2 * i)
            sink.write(key, encode(frame(i)), RGBDFrame.encoding(), 3 + 2 * i)
        sink.write(ep, b"end", "application/msgpack;veg.Episode/1", 100)
    frames, skipped = read_frames(path, key)
    assert len(frames) == 6 and skipped == 6 and frames[2][0, 0, 0] == 2
    assert len(first_episode_frames(path, key, ep)) == 6


@pytest.mark.process
def test_controller_names_a_simulator_answering_nan_states(procs, bus, tmp_path):
    def state(_req):
        return RobotState(joint_positions=np.full(7, np.nan), ee_position=np.array([0.4, np.nan, 0.1]))

    bus.serve(keys.rpc("robot-7", "sim", "reset"), ResetRequest, state)
    bus.serve(keys.rpc("robot-7", "sim", "step"), StepRequest, state)
    bus.declare_alive("robot-7", "sim", "fake-1")
    out = tmp_path / "nan"
    r = procs.run_veg("controller", "--task", "push-straight", "--cost", "stand-in", "--rigs", "robot-7", "--iterations", "1", "--rollouts", "2",
                      "--out", str(out), "--no-progress", timeout=120)
    assert r.returncode == 1, r.stderr[-3000:]
    assert "simulator robot-7 (reset) answered a non-finite state" in r.stderr and "ee_position" in r.stderr
    assert "Traceback" not in r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "stopped" and "robot-7" in summary["reason"]
