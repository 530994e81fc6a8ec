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


@pytest.mark.unit
def test_remap_moves_keys_by_whole_chunks_after_the_rig_and_bad_rules_are_refused(recording):
    cfg = ReplayConfig(file=str(recording), fast=True, rig="robot-3",
                       remap=("veg/robot-3/camera=veg/robot-3/cam2", "veg/robot-3/camera/front=veg/robot-3/left"))
    assert sorted(Player(cfg).keys()) == ["veg/robot-3/left/meta", "veg/robot-3/sim/robot/state"]  # the longest rule wins
    assert {k for _, k, _ in play(cfg)} == {"veg/robot-3/left/meta", "veg/robot-3/sim/robot/state"}
    chunk = ReplayConfig(file=str(recording), fast=True, remap=("veg/robot/sim/rob=veg/x",))
    assert "veg/robot/sim/robot/state" in Player(chunk).keys()  # 'rob' is no whole chunk of 'robot'
    for rule, words in (("veg/a", "OLD=NEW"), ("veg/*=veg/b", "not a pattern"), ("veg//a=veg/b", "not a Zenoh key expression")):
        with pytest.raises(ValueError, match=words):
            ReplayConfig(file=str(recording), remap=(rule,))


@pytest.mark.unit
def test_pause_holds_everything_until_resumed_and_the_pacing_goes_on_from_there(recording):
    player = Player(ReplayConfig(file=str(recording), pause=True))
    out: list[float] = []
    t = threading.Thread(target=player.run, args=(lambda k, p, e: out.append(time.monotonic()), threading.Event()), daemon=True)
    t.start()
    time.sleep(0.5)
    assert out == []  # held from the start
    resumed = time.monotonic()
    player.resume()
    t.join(10)
    assert len(out) == 5 and out[0] - resumed < 0.3
    assert out[-1] - out[0] >= 0.4 - 0.01  # the recording's own spacing after the hold, not squeezed
