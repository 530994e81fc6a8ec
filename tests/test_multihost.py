"""Several hosts, as network namespaces made by the test: perception in one, the controller and the
simulator in another, the router in a third; each host reaches only the router (a veth link to it,
no route between the others). A short learned ``veg imitate --remote objects`` goes through: its
objects service runs on the perception host, and every message between them passes the router.
Skipped, with the reason, where namespaces cannot be made (not root, no ``ip``)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time

import pytest

from tests.conftest import ROOT, wait_for

pytestmark = [pytest.mark.process, pytest.mark.train]

NAMES = ("purple_ring", "yellow_octagon")


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


class Hosts:
    """Three namespaces ``<tag>-r`` (router), ``<tag>-p`` (perception), ``<tag>-c`` (control), two
    veth links (10.77.1.0/24 router-perception, 10.77.2.0/24 router-control)."""

    def __init__(self, tag: str):
        self.r, self.p, self.c = f"{tag}-r", f"{tag}-p", f"{tag}-c"
        self.made: list[str] = []
        for ns in (self.r, self.p, self.c):
            r = _ip("netns", "add", ns)
            if r.returncode:
                raise RuntimeError(f"ip netns add {ns}: {r.stderr.strip()}")
            self.made.append(ns)
            self._ok("-n", ns, "link", "set", "lo", "up")
        for i, (ns, name) in enumerate(((self.p, "p"), (self.c, "c")), start=1):
            a, b = f"{tag[-6:]}{name}r", f"{tag[-6:]}{name}h"  # interface names: at most 15 characters
            self._ok("link", "add", a, "type", "veth", "peer", "name", b)
            self._ok("link", "set", a, "netns", self.r)
            self._ok("link", "set", b, "netns", ns)
            self._ok("-n", self.r, "addr", "add", f"10.77.{i}.1/24", "dev", a)
            self._ok("-n", ns, "addr", "add", f"10.77.{i}.2/24", "dev", b)
            self._ok("-n", self.r, "link", "set", a, "up")
            self._ok("-n", ns, "link", "set", b, "up")

    def _ok(self, *args: str) -> None:
        r = _ip(*args)
        if r.returncode:
            raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")

    def cmd(self, ns: str, *argv: str) -> list[str]:
        return ["ip", "netns", "exec", ns, *argv]

    def close(self) -> None:
        for ns in self.made:
            _ip("netns", "del", ns)  # its veth ends go with it


@pytest.fixture
def hosts():
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("network namespaces need root and iproute2's ip (here: "
                    f"{'not root' if os.geteuid() else 'no ip command'})")
    try:
        h = Hosts(f"veg{os.getpid() % 100000}")
    except RuntimeError as e:
        pytest.skip(f"cannot make network namespaces here: {e}")
    yield h
    h.close()


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """A small push-straight objects model (the trainer's recipe, fewer steps)."""
    from services.objects.config import TrainConfig
    from services.objects.fitting import train_and_save
    from services.objects.frames import sim_scenes

    out = tmp_path_factory.mktemp("objects") / "push.pt"
    path, _, names = train_and_save(sim_scenes("push-straight"), TrainConfig(out=str(out), steps=100, batch=8, names=NAMES, progress=False))
    assert tuple(names) == NAMES
    return str(path)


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
                        "--mode", "client", "--connect", "tcp/10.77.1.1:7447", log="objects.log")
        out = tmp_path / "run"
        run = subprocess.run(hosts.cmd(hosts.c, *veg, "imitate", "--task", "push-straight", "--demo-groundtruth", "--objects-model", model,
                                       "--remote", "objects", "--workers", "1", "--iterations", "1", "--rollouts", "2",
                                       "--sim-args", "--substeps 48", "--out", str(out), "--no-progress",
                                       "--mode", "client", "--connect", "tcp/10.77.2.1:7447"),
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
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        wait_for(lambda: all(p.poll() is not None for p in procs), timeout=10)
        time.sleep(0.2)
