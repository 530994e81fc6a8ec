"""Recording and replay between real processes, and recordings cut off by SIGKILL."""

import signal

import pytest

from common import keys, record
from common.messages import RGBDFrame, decode
from tests.conftest import wait_for

KEY = keys.camera_rgbd("robot", "front")


def start_recorder(procs, path, *extra):
    p = procs.veg("record", "--out", str(path), *extra)
    return p


def stop(p, sig=signal.SIGINT):
    p.send_signal(sig)
    out, _ = p.communicate(timeout=30)
    return p.returncode, out


def test_record_replay_round_trip_is_bit_exact(procs, tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    rec = start_recorder(procs, a)
    pub = procs.start("-m", "tests.helpers.publish_frames", KEY, "40", "-1", "mixed")
    assert pub.wait(timeout=60) == 0, pub.stdout.read()
    code, out = stop(rec)
    assert code == 0, out
    original = list(record.read(a))
    assert len(original) == 80
    assert {r.key for r in original} == {KEY, keys.sim_robot_state("robot")}
    assert all(r.publish_time_ns > 0 and r.log_time_ns >= r.publish_time_ns - 10**9 for r in original)

    rec2 = start_recorder(procs, b)
    replay = procs.run_veg("replay", str(a), "--fast", "--wait-s", "20")
    assert replay.returncode == 0, replay.stderr
    code, out = stop(rec2)
    assert code == 0, out
    replayed = list(record.read(b))
    assert [(r.key, r.payload, r.encoding) for r in replayed] == [(r.key, r.payload, r.encoding) for r in original]


def test_replay_remaps_rig_and_filters_topics(procs, tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    rec = start_recorder(procs, a)
    pub = procs.start("-m", "tests.helpers.publish_frames", KEY, "10", "-1", "mixed")
    assert pub.wait(timeout=60) == 0
    stop(rec)
    rec2 = start_recorder(procs, b, "--rigs", "demo")
    replay = procs.run_veg("replay", str(a), "--fast", "--rig", "demo", "--topics", "veg/robot/camera/**", "--wait-s", "20")
    assert replay.returncode == 0, replay.stderr
    stop(rec2)
    replayed = list(record.read(b))
    assert len(replayed) == 10 and {r.key for r in replayed} == {keys.camera_rgbd("demo", "front")}


def test_sigkilled_recording_still_reads(procs, tmp_path):
    a = tmp_path / "cut.mcap"
    rec = start_recorder(procs, a, "--chunk-size", "65536", "--compression", "none")
    pub = procs.start("-m", "tests.helpers.publish_frames", KEY, "300")
    assert wait_for(lambda: a.exists() and a.stat().st_size > 400_000, timeout=60)
    rec.kill()
    rec.wait(timeout=10)
    pub.wait(timeout=60)
    got = list(record.read(a))
    assert 5 < len(got) < 300
    frames = [decode(r.payload, RGBDFrame, key=r.key) for r in got]
    assert [int(f.depth.data[0, 0]) for f in frames] == list(range(len(frames)))
    assert not record.info(a).complete


def test_bad_flags_fail_before_work(procs, tmp_path):
    r = procs.run_veg("record", "--out", str(tmp_path / "x.txt"))
    assert r.returncode == 2 and "must end in .mcap" in r.stderr
    r = procs.run_veg("record", "--out", str(tmp_path / "a.mcap"), "--compression", "brotli")
    assert r.returncode == 2 and "brotli" in r.stderr
    r = procs.run_veg("replay", str(tmp_path / "missing.mcap"))
    assert r.returncode == 2 and "no such recording" in r.stderr
    r = procs.run_veg("record", "--out", str(tmp_path / "nofolder" / "a.mcap"))
    assert r.returncode != 0 and "does not exist" in (r.stderr + r.stdout)
    assert not (tmp_path / "a.mcap").exists()
