"""Replay logic without a bus: pacing by log time, rate, filter, remap, loop."""

import threading
import time

import pytest

from common.messages import RobotState, encode
from common.recording.sink import McapSink
from services.recorder.config import ReplayConfig
from services.recorder.node import Player


@pytest.fixture
def recording(tmp_path):
    path = tmp_path / "r.mcap"
    t0 = 1_000_000_000
    with McapSink(path) as sink:
        for i in range(5):  # one message every 0.1 s of log time, on two keys
            key = "veg/robot/sim/robot/state" if i % 2 == 0 else "veg/robot/camera/front/meta"
            sink.write(key, encode(RobotState(t=i)), RobotState.encoding(), t0 + i * 100_000_000)
    return path


def play(config):
    out = []
    t0 = time.monotonic()
    Player(config).run(lambda k, p, e: out.append((time.monotonic() - t0, k, p)), threading.Event())
    return out


@pytest.mark.unit
@pytest.mark.slow
def test_paced_by_log_time_and_rate(recording):
    # Never early; late by at most a loaded machine's scheduling delay.
    normal = play(ReplayConfig(file=str(recording)))
    assert all(0.1 * i - 0.005 <= t < 0.1 * i + 0.3 for i, (t, _, _) in enumerate(normal))
    fast2 = play(ReplayConfig(file=str(recording), rate=2.0))
    assert all(0.05 * i - 0.005 <= t < 0.05 * i + 0.3 for i, (t, _, _) in enumerate(fast2))
    assert fast2[-1][0] < normal[-1][0]


@pytest.mark.unit
def test_filter_remap_and_loop(recording):
    out = play(ReplayConfig(file=str(recording), fast=True, topics=("veg/robot/sim/**",), rig="demo"))
    assert [k for _, k, _ in out] == ["veg/demo/sim/robot/state"] * 3
    stop = threading.Event()
    seen = []

    def publish(k, p, e):
        seen.append(k)
        if len(seen) == 12:
            stop.set()

    stats = Player(ReplayConfig(file=str(recording), fast=True, loop=True)).run(publish, stop)
    assert len(seen) == 12 and stats.loops >= 2


@pytest.mark.unit
def test_bad_replay_config():
    with pytest.raises(ValueError, match="rate"):
        ReplayConfig(file="x.mcap", rate=0)
    with pytest.raises(ValueError, match="no such recording"):
        Player(ReplayConfig(file="/nonexistent.mcap"))


@pytest.mark.unit
def test_replay_starts_later_in_the_recording(recording):
    from common.messages import decode

    out = play(ReplayConfig(file=str(recording), fast=True, start_s=0.25))
    assert [decode(p, RobotState).t for _, _, p in out] == [3, 4]  # messages at 0.3 and 0.4 s
    with pytest.raises(ValueError, match="start_s"):
        ReplayConfig(file=str(recording), start_s=-1)
