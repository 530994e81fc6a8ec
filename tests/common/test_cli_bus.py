"""``veg keys`` and ``veg call`` (common/cli_bus.py), run as their README lines say."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from common.cli_bus import find_procedure, request_from_json
from common.procedures import SIM
from tests.conftest import ROOT


@pytest.mark.unit
def test_requests_are_built_from_json_and_bad_ones_named():
    assert find_procedure("sim.reset") is SIM.reset
    r = request_from_json(SIM.reset, '{"task": "push-straight", "seed": 3, "variation": {"clutter": 2}}')
    assert (r.task, r.seed, r.variation) == ("push-straight", 3, {"clutter": 2})
    u = request_from_json(SIM.step, '{"u": [0.01, 0, 0, 0]}').u
    assert u.dtype == np.float64 and u.tolist() == [0.01, 0.0, 0.0, 0.0]
    for name, text, words in (("sim.step", '{"u": [1, 2]}', r"shape \(2,\)"), ("sim.reset", '{"tsk": "x"}', "no field tsk"),
                              ("sim.reset", "[1]", "JSON object"), ("sim.reset", "{", "not JSON")):
        with pytest.raises(ValueError, match=words):
            request_from_json(find_procedure(name), text)
    with pytest.raises(ValueError, match="known: sim.reset"):
        find_procedure("sim.nope")


@pytest.mark.unit
def test_call_refuses_before_the_bus(veg):
    r = veg("call", "sim.step", '{"u": [1, 2]}')
    assert r.returncode == 2 and "StepRequest.u: shape (2,), expected (4)" in r.stderr
    r = veg("call", "--list")
    assert r.returncode == 0 and "sim.reset" in r.stdout and "ResetRequest(task, seed, variation)" in r.stdout
    assert veg("keys", "--duration", "0").returncode == 2


@pytest.mark.process
def test_call_drives_the_sim_and_keys_lists_what_it_publishes(procs):
    procs.veg("sim", "--rig", "robot", "--substeps", "48")
    r = procs.run_veg("call", "sim.reset", '{"task": "push-straight", "seed": 2}', "--rig", "robot", "--timeout", "60", timeout=120)
    assert r.returncode == 0 and "veg/robot/@rpc/sim/reset -> RobotState" in r.stdout, r.stderr[-2000:]
    keys = subprocess.Popen([sys.executable, "-m", "common.cli", "keys", "veg/robot/**", "--duration", "6", "--json"], env=procs.env(),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    procs.procs.append(keys)
    time.sleep(1.5)  # its session up and subscribed
    for _ in range(3):
        r = procs.run_veg("call", "sim.step", '{"u": [0.01, 0, 0, 0]}', "--rig", "robot", "--timeout", "60", timeout=120)
        assert r.returncode == 0 and "RobotState" in r.stdout, r.stderr[-2000:]
    out, err = keys.communicate(timeout=60)
    assert keys.returncode == 0 and "listening on veg/robot/**" in err, err
    rows = {j["key"]: j for j in map(json.loads, out.splitlines())}
    assert rows["veg/robot/sim/robot/state"]["schema"].startswith("veg.RobotState/") and rows["veg/robot/sim/robot/state"]["count"] >= 1
    r = procs.run_veg("call", "sim.status", "--rig", "robot", timeout=60)
    assert r.returncode == 0 and "t=3" in r.stdout and "task='push-straight'" in r.stdout, r.stdout


@pytest.mark.process
def test_pub_sends_a_message_that_echo_receives(procs):
    echo = subprocess.Popen([sys.executable, "-m", "common.cli", "echo", "veg/robot/sim/robot/action", "-n", "2"], env=procs.env(),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    procs.procs.append(echo)
    r = procs.run_veg("pub", "veg/robot/sim/robot/action", "veg.Action", '{"u": [0.01, 0, 0, 0]}', "-n", "2", "--wait-s", "20", timeout=60)
    assert r.returncode == 0 and "published 2 veg.Action on veg/robot/sim/robot/action" in r.stdout, r.stderr
    out, err = echo.communicate(timeout=60)
    lines = [x for x in out.splitlines() if x.startswith("veg/robot/sim/robot/action")]
    assert len(lines) == 2 and all("veg.Action" in x and "u=[0.01, 0.0, 0.0, 0.0]" in x for x in lines), (out, err)


@pytest.mark.unit
def test_pub_refuses_patterns_unknown_schemas_and_bad_fields(veg):
    assert "one key, not a pattern" in veg("pub", "veg/robot/**", "veg.Action").stderr
    assert "no message schema 'veg.Nope'" in veg("pub", "veg/robot/x", "veg.Nope").stderr
    r = veg("pub", "veg/robot/x", "veg.Action", '{"u": [1]}')
    assert r.returncode == 2 and "Action.u: shape (1,)" in r.stderr
