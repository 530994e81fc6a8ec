"""common/recording/header.py: a payload's header fields, read without decoding the message."""

import msgpack
import pytest

from common.recording.header import read_header, read_seq, read_stamp_ns
from tests.helpers.small_recordings import state

pytestmark = pytest.mark.unit


def test_header_fields_are_read_without_decoding_the_message():
    p = state(3, stamp_ns=123)
    assert read_header(p) == {"stamp_ns": 123, "frame_id": "", "seq": 3}
    assert (read_stamp_ns(p), read_seq(p)) == (123, 3)
    foreign = [b"", b"\x93junk", msgpack.packb([1, 2]), msgpack.packb({"header": 5}), msgpack.packb({"fields": {}}),
               msgpack.packb({"header": {"seq": -1, "stamp_ns": "x"}}), msgpack.packb({"header": {"seq": True}})]
    for payload in foreign:
        assert read_stamp_ns(payload) == 0 and read_seq(payload) is None, payload
    assert read_seq(msgpack.packb({"other": b"x" * 5000, "header": {"seq": 9}})) == 9  # skips what comes first
