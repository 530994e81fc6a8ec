"""Recording and replay between real processes, and recordings cut off by SIGKILL."""

import json
import os
import signal
import threading
from pathlib import Path

from mcap.reader import make_reader
import pytest

from common import keys
from common.bus import Bus, BusConfig
from common.messages import RGBDFrame, decode
from common.recording.channel import UNDECODABLE
from common.recording.info import info
from common.recording.reader import read
from common.recording.series import series
from services.recorder.config import ReplayConfig
from services.recorder.node import Player
from tests.conftest import wait_for
from tests.helpers import links

pytestmark = pytest.mark.process

KEY = keys.camera_rgbd("robot", "front")


def start_recorder(procs, path, *extra):
    p = procs.veg("record", "--out", str(path), *extra)
    return p


def stop(p, sig=signal.SIGINT):
    p.send_signal(sig)
    out, _ = p.communicate(timeout=30)
    return p.returncode, out


PAUSE_FRAMES = 100  # 160x120 frames (96 KB, 9.6 MB in all) sent while the recorder is stopped: ~20x what its link holds


def small_links(monkeypatch, tmp_path) -> None:
    """This test's processes (started after this) join the bus with small links (tests.helpers.links)."""
    monkeypatch.setenv("ZENOH_CONFIG", links.zenoh_config(tmp_path / "small-links.json5", links.SMALL_LINKS))


def pause_while_publishing(procs, rec, pub) -> tuple[int, str]:
    """SIGSTOP the recorder while ``pub`` (tests.helpers.publish_steady) publishes, until this
    test's own subscriber has seen PAUSE_FRAMES more frames go out (however slowly a loaded machine
    publishes: a pause of fixed length, 3 s, lost nothing when fewer frames than the link holds
    went out in it); then let both finish: (frames sent, the recorder's log)."""
    assert pub.stdout.readline().strip() == "publishing"  # matched with the recorder: subscribe only now
    with Bus(BusConfig(port=procs.port)) as bus:
        watch = bus.subscribe(KEY, None, lambda _s: None, mode="latest", history=False)
        assert wait_for(lambda: watch.stats.received >= 10, timeout=60), "no frames published"
        rec.send_signal(signal.SIGSTOP)
        try:
            before = watch.stats.received  # (this test's own link may drop some: then more went out)
            paused = wait_for(lambda: watch.stats.received >= before + PAUSE_FRAMES, timeout=60)
        finally:
            rec.send_signal(signal.SIGCONT)
    assert paused, f"the publisher sent fewer than {PAUSE_FRAMES} frames in the pause"
    assert pub.wait(timeout=60) == 0
    sent = int(pub.stdout.read().split()[-1])
    code, log = stop(rec)
    assert code == 0, log
    return sent, log


def test_record_replay_round_trip_is_bit_exact(procs, tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    rec = start_recorder(procs, a)
    pub = procs.start("-m", "tests.helpers.publish_frames", KEY, "40", "-1", "mixed")
    assert pub.wait(timeout=60) == 0, pub.stdout.read()
    code, out = stop(rec)
    assert code == 0, out
    original = list(read(a))
    assert len(original) == 80
    assert {r.key for r in original} == {KEY, keys.sim_robot_state("robot")}
    assert all(r.publish_time_ns > 0 and r.log_time_ns >= r.publish_time_ns - 10**9 for r in original)

    rec2 = start_recorder(procs, b)
    replay = procs.run_veg("replay", str(a), "--fast", "--wait-s", "20")
    assert replay.returncode == 0, replay.stderr
    code, out = stop(rec2)
    assert code == 0, out
    replayed = list(read(b))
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
    replayed = list(read(b))
    assert len(replayed) == 10 and {r.key for r in replayed} == {keys.camera_rgbd("demo", "front")}


def test_sigkilled_recording_still_reads(procs, veg, tmp_path):
    a = tmp_path / "cut.mcap"
    rec = start_recorder(procs, a, "--chunk-size", "65536", "--compression", "none")
    pub = procs.start("-m", "tests.helpers.publish_frames", KEY, "300")
    assert wait_for(lambda: a.exists() and a.stat().st_size > 400_000, timeout=60)
    rec.kill()
    rec.wait(timeout=10)
    pub.wait(timeout=60)
    got = list(read(a))
    assert 5 < len(got) < 300
    frames = [decode(r.payload, RGBDFrame, key=r.key) for r in got]
    assert [int(f.depth.data[0, 0]) for f in frames] == list(range(len(frames)))
    assert not info(a).complete
    # The mcap library cannot read it as it is; `veg recover` makes a file it reads whole.
    with open(a, "rb") as f:
        try:
            make_reader(f).get_summary()
            readable = True
        except Exception:  # noqa: BLE001 - RecordLengthLimitExceeded, EndOfFile ...
            readable = False
    assert not readable
    # info and recover read and write files: run in this process (the same main and argv); the
    # refusal below is a real process, for the exit status the shell sees.
    assert "veg recover" in veg("info", str(a)).stdout
    r = veg("recover", str(a), str(tmp_path / "fixed.mcap"))
    assert r.returncode == 0 and f"{len(got)} messages" in r.stdout, r.stderr
    with open(tmp_path / "fixed.mcap", "rb") as f:
        reader = make_reader(f)
        bus = [m.data for _, c, m in reader.iter_messages() if not c.topic.startswith("/")]  # the frames' Foxglove views are kept beside
        assert bus == [g.payload for g in got]
    assert info(tmp_path / "fixed.mcap").complete
    r = procs.run_veg("recover", str(a), str(tmp_path / "fixed.mcap"))
    assert r.returncode == 2 and "exists" in r.stderr


def test_bad_flags_fail_before_work(procs, veg, tmp_path):
    r = veg("record", "--out", str(tmp_path / "x.txt"))
    assert r.returncode == 2 and "must end in .mcap" in r.stderr
    r = veg("record", "--out", str(tmp_path / "a.mcap"), "--compression", "brotli")
    assert r.returncode == 2 and "brotli" in r.stderr
    r = veg("replay", str(tmp_path / "missing.mcap"))
    assert r.returncode == 2 and "no such recording" in r.stderr
    r = procs.run_veg("record", "--out", str(tmp_path / "nofolder" / "a.mcap"))  # a real process: its exit status
    assert r.returncode != 0 and "does not exist" in (r.stderr + r.stdout)
    assert not (tmp_path / "a.mcap").exists()


def children(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def drain(p) -> list[str]:
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(p.stdout), daemon=True).start()
    return lines


def test_sigkilled_recorder_restarted_by_veg_up_keeps_its_recording(procs, veg, tmp_path):
    # As seen: veg up ... recorder --args recorder="--out r.mcap", SIGKILL the recorder, veg up
    # restarts it: r.mcap held 89 of 360 messages afterwards. Now r.mcap stays as it was and
    # the restart writes r.1.mcap; info and replay take both.
    out = tmp_path / "r.mcap"
    up = procs.veg("up", "recorder", "--restart-delay", "0.05", "--args", f"recorder=--out {out} --chunk-size 4096 --compression none")
    log = drain(up)
    pub = procs.start("-m", "tests.helpers.publish_steady", KEY, "50", "600")
    assert wait_for(lambda: out.exists() and sum(1 for _ in read(out)) >= 40, timeout=60), log
    (first,) = children(up.pid)
    os.kill(first, signal.SIGKILL)
    assert wait_for(lambda: first not in children(up.pid), timeout=10)
    kept = out.read_bytes()
    part = tmp_path / "r.1.mcap"
    assert wait_for(lambda: part.exists() and sum(1 for _ in read(part)) >= 20, timeout=60), log
    assert out.read_bytes() == kept
    pub.kill()
    up.send_signal(signal.SIGINT)
    assert up.wait(timeout=30) == 0, log
    before = [int(decode(r.payload, RGBDFrame).depth.data[0, 0]) for r in read(out)]
    after = [int(decode(r.payload, RGBDFrame).depth.data[0, 0]) for r in read(part)]
    assert len(before) >= 40 and len(after) >= 20 and before[-1] < after[0]
    assert series(out) == [out, part]
    got = json.loads(veg("info", str(out), "--json").stdout)  # in this process: it reads files
    assert got["messages"] == len(before) + len(after)
    assert [(p["path"], p["complete"]) for p in got["parts"]] == [(str(out), False), (str(part), True)]
    seqs = before + after
    assert got["gaps"] == seqs[-1] - seqs[0] + 1 - len(seqs) > 0  # at least the restart's downtime
    text = veg("info", str(out)).stdout
    assert "CUT OFF" in text and f"veg recover {out}" in text
    played = []
    Player(ReplayConfig(file=str(out), fast=True)).run(lambda k, p, e: played.append(p))
    assert len(played) == len(seqs)


def test_sigstopped_recorder_reports_the_gap(procs, veg, tmp_path, monkeypatch):
    # As seen: SIGSTOP the recorder for 15 s while frames stream: a third of the sequence
    # numbers were missing and the stats said dropped: 0. Now the gaps are counted.
    small_links(monkeypatch, tmp_path)
    out = tmp_path / "s.mcap"
    rec = start_recorder(procs, out)
    pub = procs.start("-m", "tests.helpers.publish_steady", KEY, "100", "6", "160", "120")
    sent, log = pause_while_publishing(procs, rec, pub)
    # Only the key's own channel: a frame Zenoh let through cut short under the congestion (seen
    # once in a CI run) is on its undecodable channel, and counted as a gap here.
    seqs = [int(decode(r.payload, RGBDFrame).depth.data[0, 0]) for r in read(out, [KEY])]
    missing = sent - len(seqs)
    assert missing > 20, f"the pause lost nothing ({sent} sent, {len(seqs)} recorded): no gap to count"
    inf = info(out)
    stats = inf.metadata["veg.recorder.stats"]
    assert inf.gaps == int(stats["gaps"]) == json.loads(stats["gaps_by_key"])[KEY] == (seqs[-1] - seqs[0] + 1 - len(seqs))
    assert inf.gaps >= missing - seqs[0] - (sent - 1 - seqs[-1])
    assert f"'gaps': {inf.gaps}" in log and "sequence numbers are missing" in log
    assert f"{inf.gaps} missing" in veg("info", str(out)).stdout


def test_sigstopped_recorder_recovers_or_counts_every_frame_of_a_publisher_with_history(procs, veg, tmp_path, monkeypatch):
    """Frames published as the sim publishes them (reliable, never blocking, a history of 8): the
    SIGSTOP drops frames on the congested link. Every frame sent is in the file or counted, by
    the header's seq from 0 (--from-start), and the bus's miss detection saw the same ones (but
    for a frame that arrived cut short: Zenoh let through one in ~5 runs, recorded as undecodable)."""
    small_links(monkeypatch, tmp_path)
    out = tmp_path / "h.mcap"
    rec = start_recorder(procs, out, "--from-start")
    pub = procs.start("-m", "tests.helpers.publish_steady", KEY, "100", "5", "160", "120", "8")
    sent, log = pause_while_publishing(procs, rec, pub)
    seqs = [int(decode(r.payload, RGBDFrame).depth.data[0, 0]) for r in read(out, [KEY])]
    stats = info(out).metadata["veg.recorder.stats"]
    missing = sent - len(seqs)
    assert missing > 20, f"the pause lost nothing ({sent} sent, {len(seqs)} recorded)"
    assert seqs == sorted(set(seqs)), "a frame twice or out of order"
    assert int(stats["gaps"]) == missing == int(stats["missed"]) + int(stats["undecodable"]), (stats, sent, len(seqs))
    assert "could not be recovered" in log


def test_garbage_on_a_recorded_key_goes_on_its_own_channel(procs, tmp_path):
    out = tmp_path / "g.mcap"
    rec = start_recorder(procs, out)
    pub = procs.start("-m", "tests.helpers.publish_frames", KEY, "20", "5")
    assert pub.wait(timeout=60) == 0
    code, log = stop(rec)
    assert code == 0, log
    chans = {c.key: c for c in info(out).channels}
    assert chans[KEY].count == 20 and chans[KEY].schema == "veg.RGBDFrame"
    assert chans[UNDECODABLE + KEY].count == 1
    assert all(decode(r.payload, RGBDFrame) for r in read(out, topics=[KEY]))
    assert info(out).metadata["veg.recorder.stats"]["undecodable"] == "1"


def test_sigstopped_recorder_loses_no_frame_of_a_publisher_whose_history_outlasts_the_pause(procs, tmp_path, monkeypatch):
    """The sim's frame history is sized to outlast a recorder's pause (SimServiceConfig.frame_history_mb):
    with a history longer than the frames sent while the recorder is stopped, each frame the
    congested link dropped is fetched again after SIGCONT: every frame is in the file, once, in order."""
    small_links(monkeypatch, tmp_path)
    out = tmp_path / "k.mcap"
    rec = start_recorder(procs, out, "--from-start")
    pub = procs.start("-m", "tests.helpers.publish_steady", KEY, "100", "5", "160", "120", str(4 * PAUSE_FRAMES))
    sent, log = pause_while_publishing(procs, rec, pub)
    seqs = [int(decode(r.payload, RGBDFrame).depth.data[0, 0]) for r in read(out, [KEY])]
    stats = info(out).metadata["veg.recorder.stats"]
    assert seqs == list(range(sent)), (len(seqs), sent, stats)
    assert int(stats["gaps"]) == int(stats["missed"]) == 0


def test_a_sigkilled_recorder_restarted_by_veg_up_loses_no_frame_of_a_publisher_with_history_and_records_none_twice(procs, tmp_path):
    """As bench/faults.py saw: the recorder SIGKILLed mid-run lost the frames of its unflushed last
    second and of its restart. Frames published as the sim publishes them (a history longer than
    that): the restarted recorder fetches them from the history, and skips those its predecessor
    had flushed, so the series holds every frame once."""
    out = tmp_path / "r.mcap"
    up = procs.veg("up", "recorder", "--restart-delay", "0.05", "--args", f"recorder=--out {out} --from-start")
    log = drain(up)
    pub = procs.start("-m", "tests.helpers.publish_steady", KEY, "50", "8", "64", "48", "1000")
    assert wait_for(lambda: out.exists() and sum(1 for _ in read(out)) >= 100, timeout=60), log
    (first,) = children(up.pid)
    os.kill(first, signal.SIGKILL)
    assert pub.wait(timeout=60) == 0
    sent = int(pub.stdout.read().split()[-1])
    part = tmp_path / "r.1.mcap"
    assert wait_for(lambda: part.exists(), timeout=30), log
    up.send_signal(signal.SIGINT)
    assert up.wait(timeout=30) == 0, "".join(log)
    before = [int(decode(r.payload, RGBDFrame).depth.data[0, 0]) for r in read(out)]
    after = [int(decode(r.payload, RGBDFrame).depth.data[0, 0]) for r in read(part)]
    assert before + after == list(range(sent)), (len(before), len(after), sent)
    stats = info(part).metadata["veg.recorder.stats"]
    assert int(stats["skipped_flushed"]) > 0 and int(stats["missed"]) == 0, stats
