"""Replay loses none of its first messages (the defect: `veg replay x.mcap --rig other`
re-recorded 716 of 718 messages, the first Episode and RobotState lost)."""

from __future__ import annotations

import signal

import pytest

from common import keys
from common.messages import Episode, Header, RobotState, encode
from common.recording.reader import read
from common.recording.sink import McapSink
from tests.conftest import wait_for

pytestmark = pytest.mark.process


def test_a_recorder_joining_a_replay_late_still_gets_its_first_messages(bus, procs, tmp_path):
    """The replay starts first (no subscriber: it goes on after --wait-s), publishes an Episode
    and a RobotState, then, 4 s of log time later, five more states. The recorder joins in
    between: the first two reach it from the replay publishers' history (zenoh.ext cache)."""
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    t0 = 1_000_000_000
    with McapSink(a) as sink:
        sink.write(keys.sim_episode("robot"), encode(Episode(header=Header(t0, "table", 0), event="reset", task="push-straight")), Episode.encoding(), t0)
        for i in range(6):
            sink.write(keys.sim_robot_state("robot"), encode(RobotState(t=i)), RobotState.encoding(), t0 + (4_000 if i else 1) * 1_000_000 + i * 10_000_000)
    replay = procs.veg("replay", str(a), "--rig", "other", "--wait-s", "0")
    assert wait_for(lambda: any(t.service == "replay" for t in bus.alive()), timeout=60)
    rec = procs.veg("record", "--out", str(b), "--rigs", "other")
    assert wait_for(lambda: any(t.service == "recorder" for t in bus.alive()), timeout=60)
    assert replay.wait(timeout=60) == 0, replay.stdout.read()
    rec.send_signal(signal.SIGINT)
    out, _ = rec.communicate(timeout=30)
    assert rec.returncode == 0, out
    got = list(read(b))
    assert sorted((r.key, r.payload) for r in got) == sorted((keys.remap_rig(r.key, "other"), r.payload) for r in read(a)), [r.key for r in got]


def test_a_paused_replay_sends_nothing_until_veg_call_resumes_it_on_the_remapped_keys(bus, procs, tmp_path):
    a = tmp_path / "a.mcap"
    with McapSink(a) as sink:
        for i in range(5):
            sink.write(keys.sim_robot_state("robot"), encode(RobotState(header=Header(10**9 + i, "table", i), t=i)), RobotState.encoding(), 10**9 + i * 10**7)
    got: list[RobotState] = []
    bus.subscribe("veg/robot/arm/**", RobotState, got.append, mode="reliable")
    replay = procs.veg("replay", str(a), "--pause", "--remap", "veg/robot/sim/robot=veg/robot/arm/one", "--wait-s", "5")
    assert wait_for(lambda: any(t.service == "replay" for t in bus.alive()), timeout=60)
    assert not wait_for(lambda: bool(got), timeout=2.0)  # held
    r = procs.run_veg("call", "replay.resume", timeout=60)
    assert r.returncode == 0, r.stderr
    assert wait_for(lambda: len(got) == 5, timeout=30), len(got)
    assert [m.t for m in got] == list(range(5))
    assert replay.wait(timeout=60) == 0
