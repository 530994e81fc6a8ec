"""Several hosts, as network namespaces made by the test: perception in one, the controller and the
simulator in another, the router in a third; each host reaches only the router (a veth link to it,
no route between the others). A short learned ``veg imitate --remote objects`` goes through: its
objects service runs on the perception host, and every message between them passes the router.
Skipped, with the reason, where namespaces cannot be made (not root, no ``ip``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.conftest import ROOT, wait_for
from tests.helpers.objects_model import small_push_model
from tools.netns import ROUTER_TO_CONTROL, ROUTER_TO_PERCEPTION, Hosts, unavailable
from tools.procs import stop_all

pytestmark = [pytest.mark.process, pytest.mark.train]

@pytest.fixture
def hosts():
    why = unavailable()
    if why:
        pytest.skip(f"cannot make network namespaces here: {why}")
    try:
        h = Hosts(f"veg{os.getpid() % 100000}")
    except RuntimeError as e:
        pytest.skip(f"cannot make network namespaces here: {e}")
    yield h
    h.close()


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return small_push_model(tmp_path_factory.mktemp("objects"))


PROBE = """
import errno, socket, sys
try:
    socket.create_connection((sys.argv[1], int(sys.argv[2])), 2).close()
    print("ok")
except OSError as e:
    print("unreachable" if e.errno in (errno.ENETUNREACH, errno.EHOSTUNREACH) else f"other {e}")
"""


def reach(hosts: Hosts, ns: str, addr: str, port: int) -> str:
    r = subprocess.run(hosts.cmd(ns, sys.executable, "-c", PROBE, addr, str(port)), capture_output=True, text=True, timeout=30)
    return r.stdout.strip() or r.stderr.strip()


def test_a_learned_imitate_goes_through_a_router_with_perception_on_another_host(hosts, model, tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("VEG_BUS_")} | {"PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT)}
    veg = [sys.executable, "-m", "common.cli"]
    procs: list[subprocess.Popen] = []

    def start(ns: str, *args: str, log: str) -> subprocess.Popen:
        f = open(tmp_path / log, "w")
        p = subprocess.Popen(hosts.cmd(ns, *veg, *args), cwd=ROOT, env=env, stdout=f, stderr=subprocess.STDOUT)
        procs.append(p)
        return p

    try:
        start(hosts.r, "router", "--listen", "tcp/10.77.1.1:7447", "--listen", "tcp/10.77.2.1:7447", log="router.log")
        # the control host reaches the router, and has no route to the perception host
        assert wait_for(lambda: reach(hosts, hosts.c, "10.77.2.1", 7447) == "ok", timeout=30)
        assert reach(hosts, hosts.c, "10.77.1.2", 7447) == "unreachable"
        objects = start(hosts.p, "objects", "--rig", "robot-0", "--model", model, "--camera", "front",
                        "--mode", "client", "--connect", ROUTER_TO_PERCEPTION, log="objects.log")
        out = tmp_path / "run"
        run = subprocess.run(hosts.cmd(hosts.c, *veg, "imitate", "--task", "push-straight", "--demo-groundtruth", "--objects-model", model,
                                       "--remote", "objects", "--workers", "1", "--iterations", "1", "--rollouts", "2",
                                       "--sim-args", "--substeps 48", "--out", str(out), "--no-progress",
                                       "--mode", "client", "--connect", ROUTER_TO_CONTROL),
                             cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
        logs = {p.name: p.read_text()[-2000:] for p in tmp_path.glob("*.log")}
        assert run.returncode == 0, run.stderr[-4000:] + json.dumps(logs, indent=1)
        s = json.loads((out / "summary.json").read_text())
        assert s["status"] == "done" and s["perception"] == "learned" and s["iterations"] == 1 and isinstance(s["success"], bool)
        assert "started objects@" not in run.stderr  # the run's objects service is the one on the perception host
        assert "started sim@robot-0" in run.stderr and "started graph@robot-0" in run.stderr
        assert s["step_ms"]["infer_ms"]["median"] > 0, s["step_ms"]  # every step's detections came from the perception host
        assert objects.poll() is None, logs["objects.log"]
    finally:
        stop_all(procs)
