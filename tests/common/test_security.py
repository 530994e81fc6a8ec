"""Mutual TLS and access control by role (common/certs.py, common/security.py, veg router --certs):
each test performs the attack it defends against, through a real router process."""

import numpy as np
import pytest

from common import keys
from common import messages as m
from common.bus import Bus, BusConfig, BusOpenError, RpcTimeout
from common.certs import make
from common.security import ROLES
from tests.conftest import free_port, wait_for


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    return str(make(tmp_path_factory.mktemp("certs")))


@pytest.mark.unit
def test_certs_make_writes_a_ca_and_one_certificate_per_role(tmp_path, veg):
    r = veg("certs", "make", str(tmp_path / "c"), "--roles", "controller,sim")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == ["ca.key", "ca.pem", "controller.key", "controller.pem", "sim.key", "sim.pem"]
    assert (tmp_path / "c" / "sim.key").stat().st_mode & 0o077 == 0  # keys readable by their owner only
    r = veg("certs", "make", str(tmp_path / "d"), "--roles", "root")
    assert r.returncode == 2 and "unknown root" in r.stderr
    with pytest.raises(ValueError, match="every endpoint must be tls/"):
        BusConfig(mode="client", connect=("tcp/127.0.0.1:7447",), certs=str(tmp_path / "c"), role="sim")
    with pytest.raises(ValueError, match="no objects.pem"):
        BusConfig(mode="client", connect=("tls/localhost:7447",), certs=str(tmp_path / "c"), role="objects")
    assert set(ROLES) >= {"controller", "sim", "graph", "objects"}


@pytest.mark.process
def test_only_authenticated_roles_join_and_each_does_only_its_part(procs, certs):
    ep = f"tls/localhost:{free_port()}"
    router = procs.veg("router", "--certs", certs, "--listen", ep)

    def bus(role):
        return Bus(BusConfig(mode="client", connect=(ep,), certs=certs, role=role, router_wait_s=30)).open()

    sim, ctl, objs, graph, cam = bus("sim"), bus("controller"), bus("objects"), bus("graph"), bus("camera")
    try:
        # No certificate of the CA: cannot join at all.
        with pytest.raises(BusOpenError, match="no Zenoh router answers"):
            Bus(BusConfig(mode="client", connect=(ep,), router_wait_s=0)).open()
        # Actions: the controller's reach the simulator, a perception service's do not.
        got = []
        sim.subscribe(keys.sim_action("robot"), m.Action, got.append, mode="reliable", history=False)
        states = []
        ctl.subscribe(keys.graph_state("robot"), m.GraphState, states.append, mode="reliable", history=False)
        steps = []
        sim.serve(keys.rpc("robot", "sim", "step"), m.StepRequest, lambda r: (steps.append(r), m.RobotState(t=len(steps)))[1])
        sim.serve(keys.rpc("robot", "sim", "status"), m.Empty, lambda r: m.EpisodeStatus(task="push-straight"))
        for b in (ctl, objs, graph):
            b.wait_peers(10)
        forged = objs.publisher(keys.sim_action("robot"), m.Action, reliable=True)
        real = ctl.publisher(keys.sim_action("robot"), m.Action, reliable=True)
        assert real.wait_matched(10)
        forged.publish(m.Action(header=m.Header.now(), u=np.full(4, 9.0)))
        real.publish(m.Action(header=m.Header.now(), u=np.full(4, 0.01)))
        assert wait_for(lambda: len(got) >= 1, timeout=10)
        # State-changing procedures: the controller's call is answered, the perception service's never arrives.
        assert ctl.call(keys.rpc("robot", "sim", "step"), m.StepRequest(), m.RobotState, timeout=10).t == 1
        with pytest.raises(RpcTimeout):
            objs.call(keys.rpc("robot", "sim", "step"), m.StepRequest(), m.RobotState, timeout=3)
        assert objs.call(keys.rpc("robot", "sim", "status"), m.Empty(), m.EpisodeStatus, timeout=10).task == "push-straight"
        # Graph states: only the graph's arrive.
        objs.publisher(keys.graph_state("robot"), m.GraphState, reliable=True).publish(m.GraphState(step=99))
        graph.publisher(keys.graph_state("robot"), m.GraphState, reliable=True).publish(m.GraphState(step=1))
        assert wait_for(lambda: len(states) >= 1, timeout=10)
        # Frames: the objects service gets them, the camera role (which only publishes frames) gets none.
        seen, peeked = [], []
        objs.subscribe(keys.camera_rgbd("robot", "front"), None, seen.append, mode="reliable", history=False)
        cam.subscribe(keys.camera_rgbd("robot", "front"), None, peeked.append, mode="reliable", history=False)
        frames = sim.publisher(keys.camera_rgbd("robot", "front"), m.RGBDFrame, reliable=True)
        assert frames.wait_matched(10)
        for _ in range(3):
            frames.publish(m.RGBDFrame(header=m.Header.now("front")))
        assert wait_for(lambda: len(seen) >= 3, timeout=10)
        # A rogue liveliness token: objects posing as a simulator is not seen.
        objs.declare_alive("robot", "sim", "rogue")
        sim.declare_alive("robot", "sim", "real")
        assert wait_for(lambda: any(t.instance == "real" for t in ctl.alive("robot", timeout=1.0)), timeout=10)
        import time

        time.sleep(1.0)
        assert [a.u.tolist() for a in got] == [[0.01] * 4], "a forged action reached the simulator"
        assert len(steps) == 1, "a forged step ran"
        assert [s.step for s in states] == [1], "a forged graph state reached the controller"
        assert not any(t.instance == "rogue" for t in ctl.alive("robot", timeout=1.0)), "a rogue sim token is listed"
        assert peeked == [], "a frame reached a role that does not read frames"
    finally:
        for b in (sim, ctl, objs, graph, cam):
            b.close()
        router.terminate()
        out, _ = router.communicate(timeout=30)
    assert "mutual TLS, access control by role" in out, out


@pytest.mark.unit
def test_a_service_without_its_certificate_stops_before_work_naming_it(tmp_path, capsys):
    from common import service

    folder = make(tmp_path / "c", roles=("controller",))
    config = BusConfig(mode="client", connect=("tls/localhost:7447",), certs=str(folder))
    with pytest.raises(SystemExit) as e:
        service.ServiceRuntime("sim", "robot", config)
    err = capsys.readouterr().err
    assert e.value.code == 2 and "veg sim: error:" in err and "no sim.pem" in err, err
