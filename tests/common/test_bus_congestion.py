"""A stopped subscriber never holds up a publisher that does not ask to block (the sim's streams)."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np

from bench.bus import make_frame
from common import keys, messages as m
from tests.conftest import wait_for


def test_a_stopped_subscriber_process_does_not_slow_a_publisher(bus, procs):
    """SIGSTOP a real subscriber (``veg hz``): its link fills up. A ``block=False`` publisher's
    puts stay sub-millisecond (dropped for that subscriber only); a ``block=True`` one (replay,
    benchmarks) is held up, which shows the link really was congested."""
    hz = procs.veg("hz", "veg/robot/camera/**")
    frame = make_frame(np.random.default_rng(0))
    free = bus.publisher(keys.camera_rgbd("robot", "front"), m.RGBDFrame, reliable=True, block=False)
    held = bus.publisher(keys.camera_rgbd("robot", "wrist"), m.RGBDFrame, reliable=True, block=True)
    assert free.wait_matched(30) and held.wait_matched(30)

    def puts(pub, n):
        took = []
        for _ in range(n):
            t0 = time.perf_counter()
            pub.publish(frame)
            took.append(time.perf_counter() - t0)
            time.sleep(1 / 30)
        return np.array(took)

    before = puts(free, 20)
    os.kill(hz.pid, signal.SIGSTOP)
    try:
        during = puts(free, 60)  # 2 s of 1.5 MB frames at 30 Hz: far more than the socket buffers hold
        resume = threading.Timer(1.5, os.kill, (hz.pid, signal.SIGCONT))
        resume.start()
        blocked = puts(held, 1)[0]
        resume.join()
    finally:
        os.kill(hz.pid, signal.SIGCONT)
    # A publisher held by the stopped link waits for it (the blocking one below: > 0.5 s); one put in
    # 60 that the 2-core scheduler delays is not that (a fresh-clone run saw 0.156 s once beside
    # medians of 0.9 ms), so the longest put is held to the same 0.5 s line, the typical ones tight.
    assert np.median(during) < 0.005 and np.percentile(during, 90) < 0.02 and during.max() < 0.5, (
        np.median(before), np.median(during), np.percentile(during, 90), during.max())
    assert blocked > 0.5, f"the blocking publisher was not held up ({blocked:.3f} s): the subscriber's link was not congested"


def test_a_stopped_recorder_does_not_slow_the_sim(bus, procs, tmp_path):
    """The defect: SIGSTOP the recorder while stepping the sim: one step took 5.05 s (the sim's
    publishers blocked on the recorder's full link). Steps during a 3 s stop must take what
    steps took before (a bound with slack for a loaded machine; the defect costs seconds)."""
    sim = procs.veg("sim", "--rig", "robot", "--substeps", "24", "--width", "640", "--height", "480")  # 1.5 MB frames fill the link fast
    rec = procs.veg("record", "--out", str(tmp_path / "r.mcap"))
    assert wait_for(lambda: {t.service for t in bus.alive("robot")} >= {"sim", "recorder"}, timeout=60), "sim/recorder did not come up"
    reset, step = keys.rpc("robot", "sim", "reset"), keys.rpc("robot", "sim", "step")

    def steps(until: float) -> np.ndarray:
        took = []
        while time.monotonic() < until:
            t0 = time.monotonic()
            s = bus.call(step, m.StepRequest(u=np.zeros(4)), m.RobotState, timeout=30)
            took.append(time.monotonic() - t0)
            if s.t >= 25:
                bus.call(reset, m.ResetRequest(task="push-straight", seed=1), m.RobotState, timeout=30)
        return np.array(took)

    bus.call(reset, m.ResetRequest(task="push-straight", seed=1), m.RobotState, timeout=60)
    before = steps(time.monotonic() + 2.0)
    os.kill(rec.pid, signal.SIGSTOP)
    try:
        during = steps(time.monotonic() + 3.0)
    finally:
        os.kill(rec.pid, signal.SIGCONT)
    assert sim.poll() is None and rec.poll() is None
    figures = f"before: median {np.median(before) * 1e3:.1f} max {before.max() * 1e3:.1f} ms; during: median {np.median(during) * 1e3:.1f} max {during.max() * 1e3:.1f} ms"
    print(figures)
    assert during.max() < before.max() + 0.25, figures
    assert np.median(during) < 1.5 * np.median(before) + 0.03, figures
