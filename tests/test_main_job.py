"""The main job end to end, as ``make demo`` runs it on a tiny budget: the simulated hand records a
demonstration, ``veg imitate`` trains the scene's detector on the recording, parses it with learned
perception (objects and hands services, each its own process), registers it, and learns by PILQR with
every worker service its own process; then a second run on the same recording and scene skips the
training and the parse, from the cache."""

import json

import pytest

pytestmark = [pytest.mark.process, pytest.mark.train]


def test_one_recording_in_a_skill_out_with_learned_perception_and_the_cost_falls(procs, tmp_path):
    out, cache = tmp_path / "run", tmp_path / "cache"
    r = procs.run_veg("imitate", "--task", "push-straight", "--record-demo", "--seed", "5", "--objects-steps", "120",
                      "--iterations", "3", "--rollouts", "4", "--workers", "2", "--out", str(out), "--cache", str(cache),
                      "--no-progress", timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["task"] == "push-straight" and s["perception"] == "learned" and s["demo_perception"] == "learned"
    assert s["cost"] == "graph" and s["iterations"] == 3 and isinstance(s["success"], bool)
    assert {"record_demo", "objects_train", "parse", "register", "rollouts", "final"} <= set(s["stage_s"])
    # learned throughout: the robot side's detector and the parse's are the one trained here, no simulator pose read
    assert s["run"]["objects_model"].startswith(str(cache)) and s["registration"]["by"] == "learned"
    assert s["retiming"]["speed_m"] > 0 and s["retiming"]["reach_steps"] >= 0  # from the arm's start that locate read
    mean = [h["mean_execution_cost"] for h in s["history"]]
    assert mean[-1] < mean[0], mean  # the graph cost of the noise-free execution falls
    assert (out / "demo.mcap").is_file() and (out / "demo.png").is_file() and (out / "cost.png").is_file()
    import cv2

    sheet = cv2.imread(str(out / "final_rollout.png"))  # the demonstration's row over the robot's, 4 steps each (4:3 frames)
    assert sheet is not None and abs(sheet.shape[0] / sheet.shape[1] - 2 * 3 / (4 * 4)) < 0.01, None if sheet is None else sheet.shape
    assert "the report is in" in r.stderr and "objects_train" in r.stderr.split("the report is in")[0].splitlines()[-1]
    # a second run on the same recording and robot scene: trained and parsed from the cache, and it says so
    r2 = procs.run_veg("imitate", "--task", "push-straight", "--demo", str(out / "demo.mcap"), "--seed", "5", "--objects-steps", "120",
                       "--iterations", "1", "--rollouts", "2", "--workers", "1", "--out", str(tmp_path / "again"), "--cache", str(cache),
                       "--no-progress", timeout=600)
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert "training skipped" in r2.stderr and "parse skipped" in r2.stderr
    s2 = json.loads((tmp_path / "again" / "summary.json").read_text())
    assert s2["run"]["objects_model"] == s["run"]["objects_model"] and s2["stage_s"]["objects_train"] < 5


def test_ctrl_c_while_the_detector_trains_still_leaves_a_summary_with_every_fact(procs, tmp_path):
    import signal

    from tests.conftest import wait_for

    out = tmp_path / "run"
    p = procs.veg("imitate", "--task", "push-straight", "--record-demo", "--seed", "6", "--out", str(out), "--cache", "",
                  "--no-progress")
    lines: list[str] = []
    import threading

    threading.Thread(target=lambda: lines.extend(p.stdout), daemon=True).start()
    assert wait_for(lambda: any("training the objects detector" in x for x in lines), timeout=240), "".join(lines)[-3000:]
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=120) == 130, "".join(lines)[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "stopped" and s["reason"].startswith("interrupted") and s["success"] is None
    assert s["task"] == "push-straight" and s["seed"] == 6 and s["perception"] == "learned" and s["wall_s"] > 0
    assert "demo.mcap" in s["files"]  # what it had done is named
