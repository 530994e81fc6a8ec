"""The bus between real processes on loopback."""

import threading
import time

import numpy as np
import pytest

from common import keys, messages as m
from common.bus import Bus, BusConfig, RemoteError, RpcTimeout
from tests.conftest import wait_for
from tests.helpers.publish_frames import frame

KEY = keys.camera_rgbd("robot", "front")


@pytest.mark.process
def test_frames_between_processes(bus, procs):
    got = []
    bus.subscribe(KEY, m.RGBDFrame, got.append, mode="reliable")
    p = procs.start("-m", "tests.helpers.publish_frames", KEY, "50")
    assert p.wait(timeout=60) == 0, p.stdout.read()
    assert wait_for(lambda: len(got) == 50)
    assert [int(f.depth.data[0, 0]) for f in got] == list(range(50))
    assert [f.header.seq for f in got] == list(range(50))


@pytest.mark.process
def test_garbage_is_counted_and_dropped_and_the_stream_goes_on(bus, procs):
    got = []
    sub = bus.subscribe(KEY, m.RGBDFrame, got.append, mode="reliable")
    p = procs.start("-m", "tests.helpers.publish_frames", KEY, "20", "10")
    assert p.wait(timeout=60) == 0
    assert wait_for(lambda: len(got) == 20)
    assert sub.stats.malformed == 1 and sub.stats.delivered == 20


@pytest.mark.process
def test_latest_mode_keeps_only_the_newest(bus):
    seen, release, started = [], threading.Event(), threading.Event()

    def slow(msg):
        started.set()
        release.wait(5)
        seen.append(msg.t)

    sub = bus.subscribe("veg/robot/x/state", m.RobotState, slow, mode="latest")
    pub = bus.publisher("veg/robot/x/state", m.RobotState)
    pub.wait_matched(5)
    pub.publish(m.RobotState(t=0))
    assert started.wait(10)  # the handler holds message 0 (received alone is not enough: it could still be overwritten)
    for t in range(1, 10):
        pub.publish(m.RobotState(t=t))
    wait_for(lambda: sub.stats.received == 10)
    release.set()
    assert wait_for(lambda: seen and seen[-1] == 9)
    assert seen == [0, 9] and sub.stats.overwritten == 8


@pytest.mark.process
def test_publish_numbers_messages_unless_asked_to_keep_their_header(bus):
    got = []
    bus.subscribe("veg/robot/x/state", m.RobotState, got.append, mode="reliable")
    pub = bus.publisher("veg/robot/x/state", m.RobotState, reliable=True)
    pub.wait_matched(5)
    pub.publish(m.RobotState(header=m.Header(5, "front", 41), t=0))  # numbered by the publisher: seq 0
    pub.publish(m.RobotState(header=m.Header(6, "front", 41), t=1), keep_header=True)  # a result of source frame 41
    assert wait_for(lambda: len(got) == 2)
    assert [(g.header.seq, g.header.stamp_ns, g.header.frame_id) for g in got] == [(0, 5, "front"), (41, 6, "front")]


@pytest.mark.process
def test_handler_errors_do_not_stop_the_subscription(bus):
    got = []

    def handler(msg):
        if msg.t == 1:
            raise RuntimeError("boom")
        got.append(msg.t)

    sub = bus.subscribe("veg/robot/x/state", m.RobotState, handler, mode="reliable")
    pub = bus.publisher("veg/robot/x/state", m.RobotState, reliable=True)
    pub.wait_matched(5)
    for t in range(3):
        pub.publish(m.RobotState(t=t))
    assert wait_for(lambda: got == [0, 2])
    assert sub.stats.handler_errors == 1


@pytest.mark.process
def test_rpc_reply_error_and_timeout(bus_port):
    with Bus(BusConfig(port=bus_port)) as server, Bus(BusConfig(port=bus_port)) as client:
        def reset(req):
            if req.task == "nope":
                raise ValueError("unknown task 'nope'")
            return m.RobotState(t=req.seed)

        server.serve(keys.rpc("robot", "sim", "reset"), m.ResetRequest, reset)  # call() waits until the client sees it
        assert client.call(keys.rpc("robot", "sim", "reset"), m.ResetRequest(seed=5), m.RobotState).t == 5
        with pytest.raises(RemoteError) as e:
            client.call(keys.rpc("robot", "sim", "reset"), m.ResetRequest(task="nope"), m.RobotState)
        assert e.value.kind == "ValueError" and "nope" in e.value.text
        with pytest.raises(RemoteError, match="DecodeError"):
            client.call(keys.rpc("robot", "sim", "reset"), m.Action(), m.RobotState)
        with pytest.raises(RpcTimeout, match="veg list"):
            client.call(keys.rpc("robot", "nobody", "reset"), m.ResetRequest(), m.RobotState, timeout=0.5)


@pytest.mark.unit
@pytest.mark.parametrize(
    "kw,text",
    [({"mode": "router"}, "mode"), ({"connect": ("127.0.0.1:7447",)}, "endpoint"), ({"port": 0}, "port"), ({"config_file": "/nonexistent.json5"}, "does not exist")],
)
def test_bad_bus_config_is_named(kw, text):
    with pytest.raises(ValueError, match=text):
        BusConfig(**kw)


@pytest.mark.unit
def test_bus_config_from_env():
    c = BusConfig.from_env({"VEG_BUS_MODE": "client", "VEG_BUS_CONNECT": "tcp/10.1.2.3:7447, tcp/10.1.2.4:7447", "VEG_BUS_PORT": "7600"})
    assert c.mode == "client" and c.connect == ("tcp/10.1.2.3:7447", "tcp/10.1.2.4:7447") and c.port == 7600
    assert BusConfig.from_env(c.to_env()) == c
    with pytest.raises(ValueError, match="VEG_BUS_PORT"):
        BusConfig.from_env({"VEG_BUS_PORT": "x"})


@pytest.mark.process
def test_actions_after_the_episode_end_log_one_line_not_a_traceback_each(bus, procs):
    """The defect: every action received after an episode was over logged a 10-line traceback at
    ERROR (21 tracebacks for 21 messages). Now: one line per kind of failure, rate-limited."""
    sim = procs.veg("sim", "--rig", "robot", "--substeps", "24", "--no-publish-frames", "--no-ground-truth")
    assert wait_for(lambda: any(t.service == "sim" for t in bus.alive("robot")), timeout=60), sim.poll()
    bus.call(keys.rpc("robot", "sim", "reset"), m.ResetRequest(task="push-straight", seed=0), m.RobotState, timeout=60)
    while True:
        s = bus.call(keys.rpc("robot", "sim", "status"), m.Empty(), m.EpisodeStatus, timeout=30)
        if s.done:
            break
        bus.call(keys.rpc("robot", "sim", "step"), m.StepRequest(u=np.zeros(4)), m.RobotState, timeout=30)
    actions = bus.publisher(keys.sim_action("robot"), m.Action, reliable=True)
    assert actions.wait_matched(10)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: [lines.append(line) for line in sim.stdout], daemon=True)
    reader.start()
    for _ in range(21):
        actions.publish(m.Action(header=m.Header.now(), u=np.zeros(4)))  # stamped: a stale action is not applied
    # The first refusal is logged while the sim runs; stopping it then hands it what it has queued.
    assert wait_for(lambda: any("EpisodeOver" in line for line in lines), timeout=30), "".join(lines)
    sim.terminate()
    assert sim.wait(timeout=30) == 0
    reader.join(timeout=10)
    out = "".join(lines)
    failures = [line for line in out.splitlines() if "EpisodeOver" in line]
    assert "Traceback" not in out and 1 <= len(failures) <= 2, out


@pytest.mark.process
def test_client_mode_without_a_router_is_a_named_error_with_status_2(procs):
    from tests.conftest import free_port

    nobody = f"tcp/127.0.0.1:{free_port()}"
    for argv in (("list", "--mode", "client", "--connect", nobody), ("sim", "--mode", "client", "--connect", nobody)):
        r = procs.run_veg(*argv, "--router-wait-s", "1")
        assert r.returncode == 2, (argv, r.stderr)
        assert "Traceback" not in r.stderr and f"no Zenoh router answers at {nobody}" in r.stderr, r.stderr


@pytest.mark.process
def test_published_payloads_are_whole_although_the_encode_buffer_is_reused(bus):
    """A publisher encodes into a buffer it reuses for the next message: each put must have taken
    its own copy. Large and small frames back to back, from two threads on one publisher."""
    got = []
    bus.subscribe(KEY, m.RGBDFrame, got.append, mode="reliable")
    pub = bus.publisher(KEY, m.RGBDFrame, reliable=True)
    assert pub.wait_matched(5)
    sizes = {i: (640, 480) if i % 3 == 0 else (16, 12) for i in range(24)}

    def send(ids):
        for i in ids:
            pub.publish(frame(i, *sizes[i]))

    threads = [threading.Thread(target=send, args=(range(k, 24, 2),)) for k in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert wait_for(lambda: len(got) == 24)
    for f in got:
        i = int(f.depth.data[0, 0])
        assert f.depth.data.shape == sizes[i][::-1] and (f.depth.data == i).all() and (f.color.data == i).all()
    assert sorted(int(f.depth.data[0, 0]) for f in got) == list(range(24))


@pytest.mark.unit
def test_rust_log_turns_on_zenohs_own_log(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    from tests.conftest import free_port

    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).resolve().parents[2])!r})\n"
            f"from common.bus import Bus, BusConfig\nwith Bus(BusConfig(port={free_port()})):\n    pass\n")
    env = {k: v for k, v in __import__("os").environ.items() if k != "RUST_LOG"}
    quiet = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env)
    loud = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env={**env, "RUST_LOG": "zenoh=info"})
    assert quiet.returncode == 0 and loud.returncode == 0, loud.stderr
    assert "Zenoh can be reached at" in loud.stderr + loud.stdout and "Zenoh can be reached at" not in quiet.stderr + quiet.stdout


@pytest.mark.process
def test_a_client_started_before_its_router_waits_for_it_and_veg_router_serves(procs):
    """Start order across hosts must not matter: the client keeps trying (logging it), then the
    router comes up and the client's command goes through."""
    from tests.conftest import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    client = procs.veg("list", "--mode", "client", "--connect", ep, "--router-wait-s", "60")
    time.sleep(3.0)
    assert client.poll() is None  # still waiting
    router = procs.veg("router", "--listen", ep)
    out, _ = client.communicate(timeout=90)
    assert client.returncode == 0 and "no live services" in out, out
    assert f"no Zenoh router answers at {ep} yet" in out, out
    router.terminate()
    rout, _ = router.communicate(timeout=30)
    assert router.returncode == 0 and f"listening on {ep}" in rout, rout
