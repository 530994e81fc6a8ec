"""RPC: a state-changing procedure runs at most once per request; slow and absent services are
both timeouts that name the service."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

from common import keys, messages as m
from common.bus import Bus, BusConfig, RemoteError, RpcTimeout
from tests.conftest import wait_for

pytestmark = pytest.mark.process

STEP = keys.rpc("robot", "sim", "step")
RESET = keys.rpc("robot", "sim", "reset")


def test_a_step_runs_once_when_the_sim_is_stopped_during_the_call(bus_port, procs, tmp_path, monkeypatch):
    """The defect: SIGSTOP the sim during a step for longer than Zenoh's lease (10 s by default):
    the link is dropped, the query ends with no reply, the old client sent the step again and the
    sim, once resumed, ran both (t advanced by 2). The lease is shortened to 1 s here so that a
    3 s pause reproduces the 15 s one of the report. Many substeps make a step long enough that
    the sim is stopped inside it (it then finishes the step after the link is gone)."""
    conf = tmp_path / "lease.json5"
    conf.write_text("{ transport: { link: { tx: { lease: 1000, keep_alive: 4 } } } }")
    monkeypatch.setenv("ZENOH_CONFIG", str(conf))
    sim = procs.veg("sim", "--rig", "robot", "--substeps", "600", "--no-publish-frames", "--no-ground-truth")
    with Bus(BusConfig(port=bus_port, config_file=str(conf))) as bus:
        assert wait_for(lambda: any(t.service == "sim" for t in bus.alive("robot")), timeout=60), "sim did not come up"
        assert bus.call(RESET, m.ResetRequest(task="push-straight", seed=1), m.RobotState, timeout=60).t == 0
        assert bus.call(STEP, m.StepRequest(u=np.zeros(4)), m.RobotState, timeout=30).t == 1
        t0 = time.monotonic()
        one = bus.call(STEP, m.StepRequest(u=np.zeros(4)), m.RobotState, timeout=30)
        step_s = time.monotonic() - t0
        stop = threading.Timer(min(0.1, step_s / 3), os.kill, (sim.pid, signal.SIGSTOP))
        resume = threading.Timer(3.0, os.kill, (sim.pid, signal.SIGCONT))
        stop.start()
        resume.start()
        try:
            t0 = time.monotonic()
            during = bus.call(STEP, m.StepRequest(u=np.zeros(4)), m.RobotState, timeout=30)
            waited = time.monotonic() - t0
        finally:
            stop.join()
            resume.join()
            os.kill(sim.pid, signal.SIGCONT)
        after = bus.call(STEP, m.StepRequest(u=np.zeros(4)), m.RobotState, timeout=30)
        status = bus.call(keys.rpc("robot", "sim", "status"), m.Empty(), m.EpisodeStatus, timeout=30)
    assert one.t == 2 and waited > 2.5, (step_s, waited)  # the call did wait for the stopped sim
    assert (during.t, after.t, status.t) == (3, 4, 4), "a step ran twice"


def test_a_repeated_request_id_gets_the_first_reply_and_does_not_run_again(bus_port):
    with Bus(BusConfig(port=bus_port)) as server, Bus(BusConfig(port=bus_port)) as client:
        count = [0]

        def step(req):
            count[0] += 1
            return m.RobotState(t=count[0])

        served = server.serve(STEP, m.StepRequest, step, once=True)
        free = server.serve(keys.rpc("robot", "sim", "render"), m.StepRequest, step)  # not once: repeats run
        assert client.call(STEP, m.StepRequest(), m.RobotState, timeout=10).t == 1
        payload = m.encode(m.StepRequest())
        ts = []
        for _ in range(3):  # the same request id three times, as Zenoh or a caller could resend it
            for r in client.session.get(STEP, payload=payload, encoding=m.StepRequest.encoding(), attachment=b"same-id", timeout=5):
                ts.append(m.decode(r.ok.payload.to_bytes(), m.RobotState).t)
        assert ts == [2, 2, 2] and count[0] == 2 and served.repeats == 2
        for _ in range(2):
            list(client.session.get(free.key, payload=payload, encoding=m.StepRequest.encoding(), attachment=b"same-id", timeout=5))
        assert count[0] == 4  # the guard is only on what asked for it


def test_a_slow_service_and_an_absent_one_are_both_timeouts_naming_the_service(bus_port):
    with Bus(BusConfig(port=bus_port)) as server, Bus(BusConfig(port=bus_port)) as client:
        server.serve(STEP, m.StepRequest, lambda req: (time.sleep(1.5), m.RobotState())[1], once=True)
        assert wait_for(lambda: client._wait_for_service(STEP, time.monotonic() + 0.1))
        t0 = time.monotonic()
        with pytest.raises(RpcTimeout) as slow:
            client.call(STEP, m.StepRequest(), m.RobotState, timeout=0.5)
        assert time.monotonic() - t0 < 1.4
        assert not isinstance(slow.value, RemoteError) and not slow.value.absent
        assert slow.value.service == "sim@robot" and "sim@robot" in str(slow.value) and "slow" in str(slow.value)
        with pytest.raises(RpcTimeout) as absent:
            client.call(keys.rpc("robot", "nobody", "reset"), m.ResetRequest(), m.RobotState, timeout=0.5)
        assert absent.value.absent and "nobody@robot" in str(absent.value) and "veg list" in str(absent.value)
