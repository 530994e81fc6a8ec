"""A stopped subscriber never holds up a publisher that does not ask to block (the sim's streams).

Each test keeps the subscriber stopped until the publisher has sent far more than a link holds
(small links, :mod:`tests.helpers.links`: under 0.5 MB), not for a fixed time, and runs the
publisher's side with Zenoh's ``wait_before_close`` raised to 120 s: a publisher that does wait
for the stopped link (the defect) is then held until the subscriber goes on, never let go after
5 s by a closed link. So what is asserted is whether the publisher went on while the subscriber
was stopped, not how fast its puts were on a loaded machine (the timed version was flaky under
load: one put in 60 took 0.156 s beside a 0.9 ms median)."""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path

import numpy as np
import pytest

from bench.bus import make_frame
from common import keys, messages as m
from common.bus import Bus, BusConfig
from tests.conftest import wait_for
from tests.helpers import links

GO_ON_S = links.HELD_S / 2  # a put that must not be held is waited for this long; a held one is held twice that

pytestmark = pytest.mark.process


def holding_config(tmp_path: Path) -> str:
    return links.zenoh_config(tmp_path / "holding.json5", links.SMALL_LINKS, links.HOLDING)


def in_thread(fn) -> tuple[threading.Thread, threading.Event]:
    done = threading.Event()

    def run() -> None:
        fn()
        done.set()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t, done


def test_a_stopped_subscriber_process_does_not_slow_a_publisher(procs, tmp_path):
    """SIGSTOP a real subscriber (``veg hz``): its link fills up. A ``block=False`` publisher puts
    20 frames of 1.5 MB (30 MB, ~60x what the link holds) while it is still stopped: dropped for
    that subscriber only. A ``block=True`` one (replay, benchmarks) is held until it goes on,
    which shows the link really was congested."""
    hz = procs.veg("hz", "veg/robot/camera/**", "--zenoh-config", links.zenoh_config(tmp_path / "small.json5", links.SMALL_LINKS))
    frame = make_frame(np.random.default_rng(0))
    with Bus(BusConfig(port=procs.port, config_file=holding_config(tmp_path))) as bus:
        free = bus.publisher(keys.camera_rgbd("robot", "front"), m.RGBDFrame, reliable=True, block=False)
        held = bus.publisher(keys.camera_rgbd("robot", "wrist"), m.RGBDFrame, reliable=True, block=True)
        assert free.wait_matched(30) and held.wait_matched(30)
        for _ in range(5):
            free.publish(frame)
        os.kill(hz.pid, signal.SIGSTOP)
        try:
            _, went_on = in_thread(lambda: [free.publish(frame) for _ in range(20)])
            assert went_on.wait(GO_ON_S), "the non-blocking publisher was held up by the stopped subscriber"
            entered = threading.Event()
            blocked, unblocked = in_thread(lambda: (entered.set(), held.publish(frame)))
            assert entered.wait(GO_ON_S)
            # Given a second to go through, it does not (it cannot, whatever the load, while the link is full).
            assert not unblocked.wait(1.0), "the blocking publisher was not held up: the subscriber's link was not congested"
        finally:
            os.kill(hz.pid, signal.SIGCONT)
        assert unblocked.wait(GO_ON_S), "the blocking publisher did not go on once the subscriber did"
        blocked.join()


def test_a_stopped_recorder_does_not_slow_the_sim(bus, procs, tmp_path):
    """The defect: SIGSTOP the recorder while stepping the sim: one step took 5.05 s (the sim's
    publishers blocked on the recorder's full link, until Zenoh closed it). 12 steps of a 0.4 MB
    frame each (~10x what the link holds) must go through while the recorder is stopped; the sim
    runs with its links held open, so a sim that waited for the link would wait for the recorder
    (past each call's 30 s timeout, not the 5 s after which Zenoh would close the link)."""
    sim = procs.veg("sim", "--rig", "robot", "--substeps", "24", "--zenoh-config", holding_config(tmp_path))
    rec = procs.veg("record", "--out", str(tmp_path / "r.mcap"), "--zenoh-config", links.zenoh_config(tmp_path / "small.json5", links.SMALL_LINKS))
    assert wait_for(lambda: {t.service for t in bus.alive("robot")} >= {"sim", "recorder"}, timeout=60), "sim/recorder did not come up"
    reset, step = keys.rpc("robot", "sim", "reset"), keys.rpc("robot", "sim", "step")

    def steps(n: int) -> None:
        for _ in range(n):
            s = bus.call(step, m.StepRequest(u=np.zeros(4)), m.RobotState, timeout=30)
            if s.t >= 25:
                bus.call(reset, m.ResetRequest(task="push-straight", seed=1), m.RobotState, timeout=30)

    bus.call(reset, m.ResetRequest(task="push-straight", seed=1), m.RobotState, timeout=60)
    steps(3)
    os.kill(rec.pid, signal.SIGSTOP)
    try:
        steps(12)  # raises RpcTimeout if a step waits for the stopped recorder
    finally:
        os.kill(rec.pid, signal.SIGCONT)
    assert sim.poll() is None and rec.poll() is None
