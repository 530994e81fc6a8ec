"""common/recording/sink.py: bus samples into an MCAP file, read back by our reader and by the
mcap library; the sink's settings checked before a file is made."""

import pytest
from mcap.reader import make_reader

from common.messages import RobotState, encode
from common.recording.channel import UNDECODABLE
from common.recording.reader import channels, read
from common.recording.sink import McapSink
from tests.helpers.publish_frames import frame
from tests.helpers.small_recordings import RGBD, STATE, state, write

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("compression", ["none", "lz4", "zstd"])
def test_round_trip_keeps_keys_payloads_encodings_and_times(tmp_path, compression):
    out = tmp_path / "a.mcap"
    f = encode(frame(7))
    samples = [(STATE, state(i), RobotState.encoding(), 5 * 10**9 + i) for i in range(5)] + [(RGBD, f, frame(7).encoding(), 6 * 10**9)]
    with McapSink(out, compression=compression, chunk_size=1024, metadata={"veg.test": {"n": 6}}) as sink:
        for key, payload, encoding, t in samples:
            sink.write(key, payload, encoding, t)
        sink.write_undecodable(STATE, b"\x93junk", RobotState.encoding(), 7 * 10**9)
        assert sink.messages == 7 and sink.bytes == sum(len(s[1]) for s in samples) + 5
    got = list(read(out))
    assert [(r.key, r.payload, r.encoding, r.log_time_ns) for r in got[:6]] == samples
    assert [r.publish_time_ns for r in got[:5]] == [10**9 + i for i in range(5)]  # the header's stamp_ns
    assert [r.schema for r in got] == ["veg.RobotState"] * 5 + ["veg.RGBDFrame", ""]
    assert (got[6].key, got[6].payload, got[6].publish_time_ns) == (UNDECODABLE + STATE, b"\x93junk", 7 * 10**9)
    assert [r.key for r in read(out, topics=[RGBD])] == [RGBD]
    assert channels(out) == [(STATE, "veg.RobotState"), (RGBD, "veg.RGBDFrame"), (UNDECODABLE + STATE, "")]
    # The same file as the mcap library sees it: one channel per key, msgpack, the Zenoh encoding kept.
    with open(out, "rb") as fh:
        summary = make_reader(fh).get_summary()
        fh.seek(0)
        meta = {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}
    chans = {c.topic: c for c in summary.channels.values()}
    assert chans[STATE].message_encoding == "msgpack" and chans[STATE].metadata == {"zenoh_encoding": RobotState.encoding()}
    assert chans[UNDECODABLE + STATE].message_encoding == "" and chans[UNDECODABLE + STATE].schema_id == 0
    assert {s.name: s.encoding for s in summary.schemas.values()} == {"veg.RobotState": "jsonschema", "veg.RGBDFrame": "jsonschema"}
    assert summary.statistics.message_count == 7 and meta == {"veg.test": {"n": "6"}}


def test_a_message_without_a_stamp_is_published_at_its_log_time(tmp_path):
    out = tmp_path / "a.mcap"
    write(out, [(STATE, state(0, stamp_ns=0), RobotState.encoding(), 42)])
    with McapSink(tmp_path / "b.mcap") as sink:
        sink.write(STATE, state(1), RobotState.encoding(), 50, publish_time_ns=7)  # the caller's time wins
    assert [r.publish_time_ns for r in read(out)] == [42]
    assert [r.publish_time_ns for r in read(tmp_path / "b.mcap")] == [7]


def test_sink_settings_and_paths_are_checked_before_a_file_is_made(tmp_path):
    with pytest.raises(ValueError, match="compression 'brotli'"):
        McapSink(tmp_path / "a.mcap", compression="brotli")
    with pytest.raises(ValueError, match="below 1024 bytes"):
        McapSink(tmp_path / "a.mcap", chunk_size=10)
    with pytest.raises(ValueError, match="folder .*nofolder does not exist"):
        McapSink(tmp_path / "nofolder" / "a.mcap")
    assert list(tmp_path.iterdir()) == []
    write(tmp_path / "a.mcap", [(STATE, state(0), RobotState.encoding(), 1)])
    before = (tmp_path / "a.mcap").read_bytes()
    with pytest.raises(ValueError, match="exists: a recording is never overwritten"):
        McapSink(tmp_path / "a.mcap")
    assert (tmp_path / "a.mcap").read_bytes() == before
    write(tmp_path / "a.mcap", [], overwrite=True)
    assert list(read(tmp_path / "a.mcap")) == []
