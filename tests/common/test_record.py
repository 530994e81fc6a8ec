"""common/record.py on its own: MCAP round trip, header reading, gap counting, series, JSON
schemas of the channels, summaries and files cut off mid-write (no bus, no recorder)."""

import dataclasses
import json
import logging

import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader

from common import record
from common.messages import REGISTRY, Action, Header, RobotState, encode
from tests.helpers.publish_frames import frame

STATE = "veg/robot/sim/robot/state"
RGBD = "veg/robot/camera/front/rgbd"


def state(seq: int, stamp_ns: int | None = None) -> bytes:
    return encode(RobotState(header=Header(stamp_ns=10**9 + seq if stamp_ns is None else stamp_ns, seq=seq), t=seq))


def write(path, samples, **kw) -> None:
    """``samples``: (key, payload, encoding, log_time_ns)."""
    with record.McapSink(path, **kw) as sink:
        for key, payload, encoding, t in samples:
            sink.write(key, payload, encoding, t)


# --------------------------------------------------------------------------- round trip


@pytest.mark.parametrize("compression", ["none", "lz4", "zstd"])
def test_round_trip_keeps_keys_payloads_encodings_and_times(tmp_path, compression):
    out = tmp_path / "a.mcap"
    f = encode(frame(7))
    samples = [(STATE, state(i), RobotState.encoding(), 5 * 10**9 + i) for i in range(5)] + [(RGBD, f, frame(7).encoding(), 6 * 10**9)]
    with record.McapSink(out, compression=compression, chunk_size=1024, metadata={"veg.test": {"n": 6}}) as sink:
        for key, payload, encoding, t in samples:
            sink.write(key, payload, encoding, t)
        sink.write_undecodable(STATE, b"\x93junk", RobotState.encoding(), 7 * 10**9)
        assert sink.messages == 7 and sink.bytes == sum(len(s[1]) for s in samples) + 5
    got = list(record.read(out))
    assert [(r.key, r.payload, r.encoding, r.log_time_ns) for r in got[:6]] == samples
    assert [r.publish_time_ns for r in got[:5]] == [10**9 + i for i in range(5)]  # the header's stamp_ns
    assert [r.schema for r in got] == ["veg.RobotState"] * 5 + ["veg.RGBDFrame", ""]
    assert (got[6].key, got[6].payload, got[6].publish_time_ns) == (record.UNDECODABLE + STATE, b"\x93junk", 7 * 10**9)
    assert [r.key for r in record.read(out, topics=[RGBD])] == [RGBD]
    assert record.channels(out) == [(STATE, "veg.RobotState"), (RGBD, "veg.RGBDFrame"), (record.UNDECODABLE + STATE, "")]
    # The same file as the mcap library sees it: one channel per key, msgpack, the Zenoh encoding kept.
    with open(out, "rb") as fh:
        summary = make_reader(fh).get_summary()
        fh.seek(0)
        meta = {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}
    chans = {c.topic: c for c in summary.channels.values()}
    assert chans[STATE].message_encoding == "msgpack" and chans[STATE].metadata == {"zenoh_encoding": RobotState.encoding()}
    assert chans[record.UNDECODABLE + STATE].message_encoding == "" and chans[record.UNDECODABLE + STATE].schema_id == 0
    assert {s.name: s.encoding for s in summary.schemas.values()} == {"veg.RobotState": "jsonschema", "veg.RGBDFrame": "jsonschema"}
    assert summary.statistics.message_count == 7 and meta == {"veg.test": {"n": "6"}}


def test_a_message_without_a_stamp_is_published_at_its_log_time(tmp_path):
    out = tmp_path / "a.mcap"
    write(out, [(STATE, state(0, stamp_ns=0), RobotState.encoding(), 42)])
    with record.McapSink(tmp_path / "b.mcap") as sink:
        sink.write(STATE, state(1), RobotState.encoding(), 50, publish_time_ns=7)  # the caller's time wins
    assert [r.publish_time_ns for r in record.read(out)] == [42]
    assert [r.publish_time_ns for r in record.read(tmp_path / "b.mcap")] == [7]


def test_sink_settings_and_paths_are_checked_before_a_file_is_made(tmp_path):
    with pytest.raises(ValueError, match="compression 'brotli'"):
        record.McapSink(tmp_path / "a.mcap", compression="brotli")
    with pytest.raises(ValueError, match="below 1024 bytes"):
        record.McapSink(tmp_path / "a.mcap", chunk_size=10)
    with pytest.raises(ValueError, match="folder .*nofolder does not exist"):
        record.McapSink(tmp_path / "nofolder" / "a.mcap")
    assert list(tmp_path.iterdir()) == []
    write(tmp_path / "a.mcap", [(STATE, state(0), RobotState.encoding(), 1)])
    before = (tmp_path / "a.mcap").read_bytes()
    with pytest.raises(ValueError, match="exists: a recording is never overwritten"):
        record.McapSink(tmp_path / "a.mcap")
    assert (tmp_path / "a.mcap").read_bytes() == before
    write(tmp_path / "a.mcap", [], overwrite=True)
    assert list(record.read(tmp_path / "a.mcap")) == []
    with pytest.raises(FileNotFoundError, match="no such recording"):
        next(record.read(tmp_path / "none.mcap"))


# --------------------------------------------------------------------------- headers and gaps


def test_header_fields_are_read_without_decoding_the_message():
    p = state(3, stamp_ns=123)
    assert record.read_header(p) == {"stamp_ns": 123, "frame_id": "", "seq": 3}
    assert (record.read_stamp_ns(p), record.read_seq(p)) == (123, 3)
    foreign = [b"", b"\x93junk", msgpack.packb([1, 2]), msgpack.packb({"header": 5}), msgpack.packb({"fields": {}}),
               msgpack.packb({"header": {"seq": -1, "stamp_ns": "x"}}), msgpack.packb({"header": {"seq": True}})]
    for payload in foreign:
        assert record.read_stamp_ns(payload) == 0 and record.read_seq(payload) is None, payload
    assert record.read_seq(msgpack.packb({"other": b"x" * 5000, "header": {"seq": 9}})) == 9  # skips what comes first


def test_gap_counter_counts_jumps_per_key_and_starts_afresh_when_seq_goes_back():
    g = record.GapCounter()
    assert [g.see("a", s) for s in (0, 1, 2, 7, 8)] == [0, 0, 0, 4, 0]
    assert [g.see("b", s) for s in (10, 12)] == [0, 1]  # a key's first seq misses nothing
    assert g.see("a", 0) == 0 and g.see("a", 2) == 1  # a restarted publisher, then a gap after it
    assert g.see("a", 2) == 0 and g.see("a", None) == 0  # a repeat, a payload without seq
    assert g.by_key == {"a": 5, "b": 1} and g.total == 6


# --------------------------------------------------------------------------- series


def test_series_lists_parts_in_numeric_order_and_only_its_own(tmp_path):
    first = tmp_path / "r.mcap"
    assert record.series(first) == [] and record.next_in_series(first) == (first, 0)
    for name in ("r.mcap", "r.2.mcap", "r.10.mcap", "r.1.mcap", "rr.1.mcap", "r.x.mcap", "other.1.mcap", "r.1.mcap.tmp"):
        (tmp_path / name).write_bytes(b"")
    assert record.series(first) == [first, tmp_path / "r.1.mcap", tmp_path / "r.2.mcap", tmp_path / "r.10.mcap"]
    assert record.next_in_series(first) == (tmp_path / "r.11.mcap", 11)
    assert record.series(tmp_path / "r.2.mcap") == [tmp_path / "r.2.mcap"]  # a numbered part names just itself
    assert record.series(tmp_path / "r.3.mcap") == []
    # Parts whose first file is gone still form the series.
    first.unlink()
    assert record.series(first)[0] == tmp_path / "r.1.mcap" and record.next_in_series(first)[1] == 11


def test_info_and_read_series_take_every_part(tmp_path):
    first = tmp_path / "r.mcap"
    write(first, [(STATE, state(s), RobotState.encoding(), 10**9 + s * 10**8) for s in range(0, 11)])  # 10 Hz for 1 s
    write(tmp_path / "r.1.mcap", [(STATE, state(s), RobotState.encoding(), 3 * 10**9 + s) for s in (20, 21)]
          + [("veg/robot/sim/robot/action", encode(Action(u=np.zeros(4))), Action.encoding(), 3 * 10**9 + 5)])
    assert [RobotState_t(r.payload) for r in record.read_series(first, topics=[STATE])] == [*range(11), 20, 21]
    inf = record.info(first)
    assert inf.messages == 14 and inf.complete and [p.messages for p in inf.parts] == [11, 3]
    chans = {c.key: c for c in inf.channels}
    assert chans[STATE].count == 13 and chans[STATE].gaps == 9 and inf.gaps == 9  # 11..19 missing between the parts
    assert chans[STATE].rate_hz == pytest.approx(12 / (2.0 + 21e-9 - 0.0), rel=1e-6)
    assert inf.duration_s == pytest.approx(2.0 + 21e-9, abs=1e-9)
    assert chans["veg/robot/sim/robot/action"].rate_hz == 0.0  # one message: no rate
    with pytest.raises(FileNotFoundError):
        record.info(tmp_path / "none.mcap")
    with pytest.raises(FileNotFoundError):
        list(record.read_series(tmp_path / "none.mcap"))


def RobotState_t(payload: bytes) -> int:
    return msgpack.unpackb(payload)["fields"]["t"]


# --------------------------------------------------------------------------- JSON schemas


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_every_schema_describes_the_map_its_messages_encode_to(name):
    cls = REGISTRY[name]
    s = record.json_schema(cls)
    wire = msgpack.unpackb(encode(cls()) if name != "veg.RGBDFrame" else encode(frame(0)))
    assert s["title"] == name and s["properties"]["schema"] == {"const": wire["schema"]} and s["properties"]["version"] == {"const": wire["version"]}
    assert set(s["properties"]) == set(wire) == {"schema", "version", "header", "fields"}
    assert set(s["properties"]["fields"]["properties"]) == set(wire["fields"]) == {f.name for f in dataclasses.fields(cls)} - {"header"}
    json.dumps(s)  # written into the file as JSON


# --------------------------------------------------------------------------- cut off mid-write


def test_a_cut_off_file_reads_to_its_last_complete_chunk_and_recovers(tmp_path, caplog):
    full = tmp_path / "full.mcap"
    write(full, [(STATE, state(s), RobotState.encoding(), 10**9 + s) for s in range(200)], chunk_size=2048, compression="none")
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])  # as a SIGKILL leaves it: no summary, a chunk half written
    assert record.cut_off(cut) and not record.cut_off(full)
    with caplog.at_level(logging.WARNING, logger="veg.record"):
        seqs = [RobotState_t(r.payload) for r in record.read(cut)]
    assert 0 < len(seqs) < 200 and seqs == list(range(len(seqs)))
    assert "ends early after" in caplog.text and "cut off while recording?" in caplog.text
    assert record.channels(cut) == [(STATE, "veg.RobotState")]  # from the messages: there is no summary
    inf = record.info(cut)
    assert not inf.complete and inf.messages == len(seqs) and inf.gaps == 0
    got = record.recover(cut, tmp_path / "fixed.mcap")
    assert got.messages == len(seqs) and got.channels == 1 and got.stopped
    assert not record.cut_off(tmp_path / "fixed.mcap")
    assert [r.payload for r in record.read(tmp_path / "fixed.mcap")] == [r.payload for r in record.read(cut)]
    assert record.info(tmp_path / "fixed.mcap").metadata["veg.recovered"]["messages"] == str(len(seqs))
    # A complete file is copied as it was, saying so.
    again = record.recover(full, tmp_path / "copy.mcap")
    assert (again.messages, again.stopped) == (200, "")
    with pytest.raises(FileExistsError, match="choose a new name"):
        record.recover(full, tmp_path / "copy.mcap")
