"""The codec's reused-buffer encoding (what publishers put on the bus)."""

import threading

import numpy as np
import pytest

from common import codec, messages as m
from tests.helpers.publish_frames import frame

pytestmark = pytest.mark.unit


def test_encode_reused_writes_the_same_bytes_as_encode_in_any_order():
    big, small = frame(5, 640, 480), m.RobotState(t=4, joint_positions=np.arange(7.0))
    # every schema, between a large frame and a small message: the buffer shrinks and grows again
    for msg in [big, small, *(cls() for cls in m.REGISTRY.values()), big, small, frame(6, 32, 24), big]:
        assert bytes(codec.encode_reused(msg)) == codec.encode(msg), msg.SCHEMA
        assert m.decode(codec.encode_reused(msg), type(msg)).header == msg.header


def test_encode_reused_keeps_one_buffer_per_thread():
    first = codec.encode_reused(frame(1, 640, 480))
    assert codec.encode_reused(m.RobotState(t=1)) is first  # reused: no new allocation per message
    # two threads encoding at the same time each get their own buffer, whole
    barrier, out, errors = threading.Barrier(2), {}, []

    def encode_many(i: int) -> None:
        try:
            msg = frame(i, 320, 240)
            want = codec.encode(msg)
            barrier.wait(5)
            for _ in range(20):
                got = codec.encode_reused(msg)
                if bytes(got) != want:
                    errors.append(i)
            out[i] = got
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=encode_many, args=(i,)) for i in (2, 3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert not errors and out[2] is not out[3] and out[2] is not first


def test_a_thread_does_not_keep_a_huge_buffer(monkeypatch):
    monkeypatch.setattr(codec, "KEEP_BUFFER_BYTES", 1 << 20)
    huge = codec.encode_reused(frame(1, 640, 480))  # 1.5 MB, more than the limit
    small = codec.encode_reused(m.RobotState(t=1))
    assert small is not huge and small.__alloc__() < 1 << 20
    assert codec.encode_reused(m.RobotState(t=2)) is small  # below the limit: kept


def test_encode_reused_names_the_message_on_a_bad_field():
    msg = m.RobotState(t=1)
    msg.joint_positions = object()  # type: ignore[assignment]
    with pytest.raises(TypeError, match="RobotState"):
        codec.encode_reused(msg)
    assert bytes(codec.encode_reused(m.RobotState(t=2))) == codec.encode(m.RobotState(t=2))  # the buffer still works
