"""The recorder's logic without a bus: series instead of truncation, bounded queue, separated
undecodable payloads, gap counting, and recovery of a cut-off file."""

import json
import threading
import time

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from common.bus import RawSample
from common.messages import Action, Header, RobotState, encode
from common.recording.channel import UNDECODABLE
from common.recording.gaps import GapCounter
from common.recording.info import info
from common.recording.reader import cut_off, read
from common.recording.recover import recover
from common.recording.series import series
from common.recording.sink import McapSink
from services.recorder.config import RecorderConfig, ReplayConfig
from services.recorder.node import Player, RecorderNode
from tests.conftest import ROOT

STATE = "veg/robot/sim/robot/state"
ACTION = "veg/robot/sim/robot/action"


def state(seq: int) -> RawSample:
    return RawSample(STATE, encode(RobotState(header=Header(stamp_ns=10**9 + seq, seq=seq), t=seq)), RobotState.encoding(), 10**9 + seq)


def run_recorder(path, seqs, **kw) -> RecorderNode:
    node = RecorderNode(RecorderConfig(out=str(path), **kw))
    for s in seqs:
        node.on_sample(state(s))
    node.close()
    return node


@pytest.mark.unit
def test_a_restarted_recorder_continues_the_series_and_never_truncates(tmp_path):
    # compose.yaml restarts the recorder with one fixed --out; veg up does the same.
    compose = yaml.safe_load((ROOT / "compose.yaml").read_text())["services"]["recorder"]
    assert "--overwrite" not in compose["command"] and compose.get("restart", "unless-stopped") != "no"
    out = tmp_path / "r.mcap"
    first = run_recorder(out, range(0, 360))
    before = out.read_bytes()
    second = run_recorder(out, range(400, 450))  # the restart
    third = run_recorder(out, range(450, 460))
    assert (first.path, second.path, third.path) == (out, tmp_path / "r.1.mcap", tmp_path / "r.2.mcap")
    assert out.read_bytes() == before
    assert series(out) == [out, tmp_path / "r.1.mcap", tmp_path / "r.2.mcap"]
    inf = info(out)
    assert inf.messages == 420 and len(inf.parts) == 3 and inf.complete
    assert inf.gaps == 40  # seqs 360..399 were missed while the recorder was down
    assert inf.parts[1].metadata["veg.series"] == {"first": str(out), "index": "1"}
    played = []
    Player(ReplayConfig(file=str(out), fast=True)).run(lambda k, p, e: played.append(k))
    assert len(played) == 420
    # A numbered part on its own is just that file.
    assert info(tmp_path / "r.1.mcap").messages == 50


@pytest.mark.unit
def test_overwrite_replaces_the_series_only_when_asked(tmp_path):
    out = tmp_path / "r.mcap"
    run_recorder(out, range(10))
    run_recorder(out, range(10))
    assert len(series(out)) == 2
    node = run_recorder(out, range(3), overwrite=True)
    assert node.path == out and series(out) == [out] and info(out).messages == 3
    with pytest.raises(ValueError, match="never overwritten"):
        McapSink(out)


@pytest.mark.unit
def test_gaps_are_counted_per_key_in_stats_and_file(tmp_path):
    out = tmp_path / "g.mcap"
    node = RecorderNode(RecorderConfig(out=str(out)))
    for s in [*range(0, 100), *range(257, 300)]:  # 157 missing, as after a 15 s SIGSTOP
        node.on_sample(state(s))
    node.on_sample(RawSample(ACTION, encode(Action(header=Header(seq=0))), Action.encoding(), 10**9))
    node.on_sample(RawSample(ACTION, encode(Action(header=Header(seq=5))), Action.encoding(), 10**9 + 1))
    stats = node.close()
    assert stats["gaps"] == 161 and stats["dropped"] == 0
    meta = info(out).metadata["veg.recorder.stats"]
    assert json.loads(meta["gaps_by_key"]) == {STATE: 157, ACTION: 4}
    inf = info(out)
    assert {c.key: c.gaps for c in inf.channels if not c.view} == {STATE: 157, ACTION: 4}
    # A publisher that restarts numbers from 0 again: not a gap.
    counter = GapCounter()
    assert [counter.see("k", s) for s in (5, 6, 0, 1, 3)] == [0, 0, 0, 0, 1]


@pytest.mark.unit
def test_from_start_counts_the_messages_lost_before_a_keys_first_one(tmp_path):
    """The defect: a recorder up before the sim (veg demo record) whose first frame was lost on the
    way said nothing: a gap needs a seq before it. With --from-start, seq 0 is due first."""
    for from_start, gaps in ((True, 2), (False, 0)):  # without it the first seq is only a baseline (joining running streams)
        out = tmp_path / f"f{from_start}.mcap"
        stats = run_recorder(out, [2, 3, 4], from_start=from_start).stats()
        assert stats["gaps"] == gaps
        inf = info(out)
        assert inf.gaps == gaps and json.loads(inf.metadata["veg.recorder.stats"]["gaps"]) == gaps
    counter = GapCounter(from_start=True)
    assert [counter.see("k", s) for s in (0, 1, 3)] == [0, 0, 1]


@pytest.mark.unit
def test_oversized_messages_on_an_unknown_key_are_refused_and_counted(tmp_path):
    big = bytes(200_000_000)  # 15 x 200 MB, labelled veg.Action, on a key nobody uses
    node = RecorderNode(RecorderConfig(out=str(tmp_path / "o.mcap")))
    for i in range(15):
        node.on_sample(RawSample("veg/robot/nobody/knows", big, Action.encoding(), 10**9 + i))
    node.on_sample(state(0))
    stats = node.close()
    assert stats["oversized"] == 15 and stats["messages"] == 1
    assert (tmp_path / "o.mcap").stat().st_size < 100_000


@pytest.mark.unit
def test_the_queue_is_bounded_in_bytes_while_the_writer_is_stuck(tmp_path):
    node = RecorderNode(RecorderConfig(out=str(tmp_path / "q.mcap"), queue=10_000, queue_mb=10.0, max_message_mb=2.0))
    release = threading.Event()
    write = node._sink.write

    def stuck(*a, **kw):
        release.wait()
        write(*a, **kw)

    node._sink.write = stuck
    payload = encode(RobotState(t=0, joint_positions=np.zeros(120_000)))  # ~1 MB each
    assert 0.9e6 < len(payload) < 1.1e6
    for i in range(100):
        node.on_sample(RawSample(STATE, payload, RobotState.encoding(), 10**9 + i))
    assert node._queued_bytes <= 10e6
    release.set()
    stats = node.close()
    assert stats["messages"] + stats["dropped"] == 100 and 8 <= stats["messages"] <= 11


@pytest.mark.unit
def test_undecodable_payloads_go_on_their_own_named_channel(tmp_path):
    out = tmp_path / "u.mcap"
    node = RecorderNode(RecorderConfig(out=str(out)))
    rng = np.random.default_rng(0)
    for i in range(401):  # garbage labelled as actions, on the action key
        node.on_sample(RawSample(ACTION, rng.bytes(40), Action.encoding(), 10**9 + i))
    node.on_sample(RawSample(ACTION, encode(RobotState()), Action.encoding(), 10**9))  # a state labelled veg.Action
    node.on_sample(RawSample(ACTION, b"hello", "text/plain", 10**9))  # not a veg encoding at all
    node.on_sample(RawSample(ACTION, encode(Action(header=Header(seq=0))), Action.encoding(), 10**9))
    stats = node.close()
    assert stats["undecodable"] == 403 and stats["messages"] == 404
    inf = {c.key: c for c in info(out).channels}
    assert inf[ACTION].count == 1 and inf[ACTION].schema == "veg.Action"
    assert inf[UNDECODABLE + ACTION].count == 403 and inf[UNDECODABLE + ACTION].schema == ""
    # Readers of the action key see only actions; replay skips the undecodable channel.
    assert [r.key for r in read(out, topics=[ACTION])] == [ACTION]
    played = []
    Player(ReplayConfig(file=str(out), fast=True)).run(lambda k, p, e: played.append(k))
    assert played == [ACTION]


@pytest.mark.unit
@pytest.mark.slow
def test_recover_makes_a_cut_off_file_readable_by_the_mcap_library(tmp_path):
    out = tmp_path / "full.mcap"
    run_recorder(out, range(2000), chunk_size=8192, queue=5000)
    data = out.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])  # what SIGKILL leaves: no summary, a partial chunk
    with open(cut, "rb") as f, pytest.raises(Exception):  # noqa: B017 - the mcap library raises several types for a cut-off file
        make_reader(f).get_summary()
    assert cut_off(cut) and not info(cut).complete
    readable = len(list(read(cut)))
    with_views = len(list(read(cut, views=True)))  # the states' Foxglove views are kept too
    got = recover(cut, tmp_path / "fixed.mcap")
    assert got.messages == readable > 1000 and got.messages + got.views == with_views > readable and got.stopped
    with open(tmp_path / "fixed.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == with_views
        assert [m.log_time for _, c, m in reader.iter_messages() if not c.topic.startswith("/")] == [10**9 + i for i in range(readable)]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert "veg.recorder" in meta and meta["veg.recovered"]["messages"] == str(readable)
    assert info(tmp_path / "fixed.mcap").complete
    with pytest.raises(FileExistsError):
        recover(cut, tmp_path / "fixed.mcap")


@pytest.mark.unit
def test_the_default_recording_goes_under_out_and_a_named_folder_must_exist(tmp_path, monkeypatch):
    from services.recorder.config import RecorderConfig

    monkeypatch.chdir(tmp_path)
    assert RecorderConfig().out == "out/veg.mcap" and (tmp_path / "out").is_dir()
    with pytest.raises(ValueError, match="folder typo does not exist"):
        RecorderConfig(out="typo/run.mcap")


@pytest.mark.unit
def test_topics_choose_what_is_recorded_and_exclude_leaves_keys_out_counted(tmp_path):
    out = tmp_path / "t.mcap"
    cfg = RecorderConfig(out=str(out), topics=("veg/robot/sim/**",), exclude=("veg/*/sim/robot/action",))
    node = RecorderNode(cfg)
    assert node.patterns() == ["veg/robot/sim/**"]
    node.on_sample(state(0))
    node.on_sample(RawSample(ACTION, encode(Action(header=Header(stamp_ns=10**9, seq=0))), Action.encoding(), 10**9))
    node.on_sample(state(1))
    stats = node.close()
    assert [r.key for r in read(out)] == [STATE, STATE] and stats["excluded"] == 1
    default = RecorderNode(RecorderConfig(out=str(tmp_path / "r.mcap")))
    assert default.patterns() == ["veg/demo/**", "veg/robot/**"]
    default.close()
    with pytest.raises(ValueError, match="exclude: 'veg//x' is not a Zenoh key expression"):
        RecorderConfig(out=str(tmp_path / "b.mcap"), exclude=("veg//x",))


@pytest.mark.unit
def test_a_slow_stream_is_on_disk_within_a_second_not_when_a_chunk_fills(tmp_path):
    """A killed recorder keeps all but about the last second: 40 small states (a 4 MiB chunk
    would hold minutes of them) are readable from the still-open file after 1.5 s idle."""
    out = tmp_path / "slow.mcap"
    node = RecorderNode(RecorderConfig(out=str(out)))
    try:
        for s in range(40):
            node.on_sample(state(s))
        deadline = time.monotonic() + 10
        got = 0
        while time.monotonic() < deadline and got < 40:
            time.sleep(0.25)
            got = len(list(read(out)))  # the open file, as a SIGKILL would leave it
        assert got == 40 and cut_off(out)
    finally:
        node.close()
    assert len(list(read(out))) == 40 and not cut_off(out)


@pytest.mark.unit
def test_the_closing_counts_agree_with_the_per_key_counts(tmp_path):
    """Stats taken while messages were still queued (the service's final snapshot) are brought up
    to what the writer counted: the closing gaps equal the sum over keys."""
    node = RecorderNode(RecorderConfig(out=str(tmp_path / "g.mcap")))
    early = node.stats()  # before anything is written
    for s in [0, 1, 5, 6, 20]:  # 3 + 13 missing
        node.on_sample(state(s))
    final = node.close(early)
    assert final["gaps"] == sum(node.gaps.by_key.values()) == 16 and final["messages"] == 5
    assert json.loads(info(tmp_path / "g.mcap").metadata["veg.recorder.stats"]["gaps"]) == 16


@pytest.mark.unit
def test_split_mb_goes_on_in_the_next_file_of_the_series_losing_nothing(tmp_path):
    out = tmp_path / "s.mcap"
    node = RecorderNode(RecorderConfig(out=str(out), split_mb=0.002))  # ~2 KB per file: a few states each
    for s in range(40):
        node.on_sample(state(s))
    stats = node.close()
    parts = series(out)
    assert len(parts) >= 3 and parts == node.parts and not any(cut_off(p) for p in parts)
    inf = info(out)
    assert inf.messages == 40 == stats["messages"] and inf.gaps == 0
    assert [read_seq_of(r) for r in read(parts[1])][0] > 0  # the second file goes on where the first ended
    with pytest.raises(ValueError, match="split_mb"):
        RecorderConfig(out=str(tmp_path / "x.mcap"), split_mb=-1)


def read_seq_of(rec) -> int:
    from common.recording.header import read_seq

    return read_seq(rec.payload)


@pytest.mark.unit
def test_a_restarted_recorder_skips_what_its_predecessor_flushed_but_not_a_new_episode_stamped_earlier(tmp_path):
    """A robot episode's frames are stamped in simulated time from its reset: the next episode's first
    frames can be stamped before the last one's. Seen: skipping by the newest stamp flushed dropped them."""

    def sample(stamp: int, seq: int) -> RawSample:
        return RawSample(STATE, encode(RobotState(header=Header(stamp_ns=stamp, seq=seq), t=seq)), RobotState.encoding(), 10**9 + seq)

    out = tmp_path / "r.mcap"
    first = RecorderNode(RecorderConfig(out=str(out)))
    for seq in range(10):  # an episode reset at 100 s, 0.4 s of simulated time a step
        first.on_sample(sample(100 * 10**9 + seq * 4 * 10**8, seq))
    first.close()
    first._note_flushed()  # as a SIGKILL after its last flush leaves it (a clean close removes the note)
    second = RecorderNode(RecorderConfig(out=str(out)))
    for seq in range(6, 10):  # the publisher's history handed over again
        second.on_sample(sample(100 * 10**9 + seq * 4 * 10**8, seq))
    for seq in range(10, 14):  # the next episode, reset at 101 s of wall time: stamped before the last one's end
        second.on_sample(sample(101 * 10**9 + (seq - 10) * 4 * 10**8, seq))
    stats = second.close()
    assert stats["skipped_flushed"] == 4 and stats["messages"] == 4
    from common.recording.header import read_header

    assert [read_header(r.payload)["seq"] for r in read(second.path)] == [10, 11, 12, 13]
    assert not (tmp_path / "r.mcap.flushed.json").exists()  # a clean close leaves no note behind


@pytest.mark.unit
def test_a_message_handed_over_twice_is_recorded_once_and_the_gap_it_leaves_is_counted(tmp_path):
    """Seen in CI (veg demo record, its recorder SIGSTOPped until the link closed): frames written in the order
    0, 1, 32, 3, ..., 31, 32, 33, ...: seq 32 handed over twice, seq 2 never. The file has 32 once, the
    gap count says 2 is missing, and the repeat is counted."""

    def sample(seq: int) -> RawSample:
        return RawSample(STATE, encode(RobotState(header=Header(stamp_ns=10**9 + seq, seq=seq), t=seq)), RobotState.encoding(), 10**9 + seq)

    node = RecorderNode(RecorderConfig(out=str(tmp_path / "r.mcap"), from_start=True))
    for seq in [0, 1, 32, *range(3, 32), 32, 33, 34]:
        node.on_sample(sample(seq))
    stats = node.close()
    from common.recording.header import read_header

    seqs = [read_header(r.payload)["seq"] for r in read(node.path)]
    assert sorted(seqs) == [0, 1, *range(3, 35)] and len(seqs) == len(set(seqs))
    assert stats["repeated"] == 1 and stats["gaps"] == 1 and stats["messages"] == 34
