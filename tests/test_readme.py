"""The root README's examples, run as written (``veg`` = ``python -m common.cli``), with short timeouts.

Seen: after ``veg up sim camera recorder ...`` the ``veg echo`` and ``veg hz`` examples showed
nothing (the simulator published only after a reset), and ``veg hz`` named the wrong camera.
"""

import json
import re
import shlex
import signal
import subprocess
import sys
import threading
import time

import pytest

from tests.conftest import ROOT, wait_for

pytestmark = pytest.mark.process


def examples() -> list[list[str]]:
    text = (ROOT / "README.md").read_text()
    block = re.search(r"Then, for example:\n\n```sh\n(.*?)```", text, re.S).group(1)
    cmds = []
    for line in block.splitlines():
        line = line.split("  #")[0].strip()
        if line.startswith("veg "):
            cmds.append(shlex.split(line)[1:])
    return cmds


def _start(procs, cwd, args):
    p = subprocess.Popen([sys.executable, "-m", "common.cli", *args], env={**procs.env(), "PYTHONPATH": str(ROOT)}, cwd=cwd,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    procs.procs.append(p)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(p.stdout), daemon=True).start()
    return p, lines


def _stop(p, timeout=30):
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
    return p.wait(timeout=timeout)


def test_readme_examples_work_as_written(procs, bus, tmp_path):
    cmds = {c[0]: c for c in examples()}
    assert set(cmds) == {"imitate", "up", "list", "echo", "hz", "keys", "call", "replay"}, cmds
    assert cmds["hz"][1].endswith("/camera/wrist/rgbd")  # the camera the `up` example starts

    # The quickstart's `make demo` records the file the replay example reads.
    demo = procs.run_veg("demo", "record", "--task", "push-straight", "--out", str(tmp_path / "out" / "imitate-push-straight" / "demo.mcap"), timeout=180)
    assert demo.returncode == 0, demo.stderr[-2000:]

    # imitate: runs (demonstration graph recorded, simulators and graph services up, the loop started);
    # Ctrl-C still leaves a summary with the reason.
    p, lines = _start(procs, tmp_path, cmds["imitate"])
    assert wait_for(lambda: any("cost: GRAPH" in x and "NAMED ORACLE" in x for x in lines), timeout=180), "".join(lines)
    assert _stop(p) == 130, "".join(lines)[-3000:]
    summary = json.loads((tmp_path / "out" / "imitate-push-straight" / "summary.json").read_text())
    assert summary["status"] == "stopped" and summary["reason"] == "interrupted"
    # every fact a finished run's summary has, those not known yet None (seen: no seed, success or wall_s)
    facts = {"task", "seed", "success", "iterations", "first_success_iteration", "final_cost", "final_object_error_m", "wall_s",
             "perception", "demo_perception", "gripper_schedule_source", "stage_s"}
    assert facts <= set(summary), facts - set(summary)
    assert summary["task"] == "push-straight" and summary["seed"] == 0 and summary["success"] is None and summary["wall_s"] > 0

    up, up_lines = _start(procs, tmp_path, cmds["up"])
    try:
        assert wait_for(lambda: any("camera | " in x and "veg.camera: up" in x for x in up_lines), timeout=60), "".join(up_lines)
        assert wait_for(lambda: "veg.recorder: up" in "".join(up_lines), timeout=30)
        assert wait_for(lambda: "veg.sim: up" in "".join(up_lines), timeout=60), "".join(up_lines)  # it starts its episode first
        r = procs.run_veg(*cmds["list"], timeout=30)
        assert all(s in r.stdout for s in ("sim", "camera", "recorder")), r.stdout
        echo, echo_lines = _start(procs, tmp_path, cmds["echo"])
        assert echo.wait(timeout=30) == 0
        # -n 5: five messages, the low-rate streams' history (state, ground truth, episode) first
        msgs = [x for x in echo_lines if x.startswith("veg/robot/")]
        assert len(msgs) == 5 and any("veg.RGBDFrame" in x for x in msgs), "".join(echo_lines)
        # veg hz's figure against the frames this test sees arrive over the same seconds: what
        # the camera manages depends on the machine's load, what veg hz reports of it must not
        seen: list[int] = []
        bus.subscribe(cmds["hz"][1], None, lambda s: seen.append(time.monotonic_ns()), mode="reliable", history=False)
        hz, hz_lines = _start(procs, tmp_path, cmds["hz"])
        assert wait_for(lambda: sum(bool(re.search(r"wrist/rgbd: \d+\.\d Hz", x)) for x in hz_lines) >= 3, timeout=30), "".join(hz_lines)
        _stop(hz)
        rate = float(re.search(r"wrist/rgbd: (\d+\.\d) Hz", [x for x in hz_lines if " Hz" in x][-1]).group(1))
        gaps = [b - a for a, b in zip(seen, seen[1:])][-20:]
        assert len(gaps) >= 3, len(seen)
        truth = 1e9 / (sum(gaps) / len(gaps))
        assert 0.7 * truth < rate < 1.3 * truth and rate < 13.0, (rate, truth)  # and never above the camera's 10 Hz pacing
        r = procs.run_veg(*cmds["keys"], timeout=60)  # what is on the bus, with schema and rate
        assert r.returncode == 0 and "veg/robot/camera/wrist/rgbd" in r.stdout and "veg.RGBDFrame/" in r.stdout, r.stdout + r.stderr
        r = procs.run_veg(*cmds["call"], timeout=60)  # a procedure by hand
        assert r.returncode == 0 and "EpisodeStatus" in r.stdout and "task='push-straight'" in r.stdout, r.stdout + r.stderr
        replay, replay_lines = _start(procs, tmp_path, cmds["replay"])
        time.sleep(3.0)
        assert replay.poll() in (None, 0), "".join(replay_lines)
        _stop(replay)
    finally:
        assert _stop(up, timeout=60) in (0, 130)
    text = "".join(up_lines)
    assert "pybullet build time" not in text and "argv[0]=" not in text
    assert "Traceback" not in text and "Undeclared publisher" not in text
