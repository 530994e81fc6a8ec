"""The perception pipeline (common/perception.py) without a bus: latest only, replicas, bad frames
counted and dropped, the source frame's header kept."""

import logging
import threading
import time

import numpy as np
import pytest

from common.messages import Header, HandKeypoints, RawImage, RGBDFrame, encode
from common.perception import Perception, replica_of
from common.samples import RawSample

pytestmark = pytest.mark.unit

KEY = "veg/robot/camera/front/rgbd"


def frame(seq: int, stamp: int = 0) -> RGBDFrame:
    rgb = np.full((4, 6, 3), seq % 250, np.uint8)
    return RGBDFrame(header=Header(stamp or 1000 + seq, "front", seq), color=RawImage.of(rgb, "rgb8"),
                     depth=RawImage.of(np.full((4, 6), 500, np.uint16), "16UC1"))


def sample(seq: int, **kw) -> RawSample:
    return RawSample(KEY, encode(frame(seq, **kw)), RGBDFrame.encoding(), time.time_ns())


class Echo(Perception):
    """A message per frame with a header of its own (seq 0, frame_id "x"): the pipeline must put the frame's on it."""

    output = HandKeypoints

    def __init__(self, fail=None, **kw):
        super().__init__(**kw)
        self.seen: list[int] = []
        self.fail = fail or {}

    def process(self, f: RGBDFrame) -> HandKeypoints:
        self.seen.append(f.header.seq)
        if f.header.seq in self.fail:
            raise self.fail[f.header.seq]
        return HandKeypoints(header=Header(0, "x", 0), camera="front")


def test_a_slow_detector_gets_the_newest_frame_and_overwritten_ones_are_counted():
    p, out = Echo(), []
    for s in range(5):  # five frames arrive while the detector is busy
        p.offer(sample(s))
    assert p.step(out.append) and not p.step(out.append)  # one frame waits, never a queue
    assert p.seen == [4] and p.counts.overwritten == 4 and p.counts.published == 1


def test_the_source_frames_header_is_kept():
    p, out = Echo(), []
    p.offer(sample(41, stamp=123456789))
    p.step(out.append)
    h = out[0].header
    assert (h.stamp_ns, h.seq, h.frame_id) == (123456789, 41, "front")


def test_replicas_take_every_frame_exactly_once():
    reps = [Echo(replica=i, replicas=3) for i in range(3)]
    for s in range(30):
        for r in reps:
            r.offer(sample(s))
            r.step(lambda m: None)
    assert sorted(s for r in reps for s in r.seen) == list(range(30))
    assert all({s % 3 for s in r.seen} == {i} for i, r in enumerate(reps))
    assert [r.counts.skipped for r in reps] == [20, 20, 20] and sum(r.counts.overwritten for r in reps) == 0


def test_malformed_payloads_are_counted_and_dropped_and_the_pipeline_goes_on(caplog):
    p, out = Echo(), []
    caplog.set_level(logging.WARNING)
    p.offer(RawSample(KEY, b"\x00garbage", RGBDFrame.encoding(), 0))  # no header: dropped before the slot
    good = encode(frame(3))
    p.offer(RawSample(KEY, good[: len(good) // 2], RGBDFrame.encoding(), 0))  # a header, a cut body
    p.step(out.append)
    p.offer(RawSample(KEY, encode(HandKeypoints(header=Header(0, "x", 4))), HandKeypoints.encoding(), 0))  # another type
    p.step(out.append)
    p.offer(sample(5))
    p.step(out.append)
    assert p.counts.malformed == 3 and [m.header.seq for m in out] == [5] and p.seen == [5]
    assert sum("malformed" in r.message for r in caplog.records) == 1  # rate-limited: one line


def test_a_frame_process_raises_on_is_counted_one_line_per_kind(caplog):
    p, out = Echo(fail={1: ValueError("bad calibration"), 2: ValueError("bad calibration"), 3: KeyError("x")}), []
    caplog.set_level(logging.WARNING)
    for s in range(5):
        p.offer(sample(s))
        p.step(out.append)
    assert p.counts.errors == 3 and [m.header.seq for m in out] == [0, 4]
    lines = [r.message for r in caplog.records if "dropped frame" in r.message]
    assert len(lines) == 2 and "ValueError: bad calibration" in lines[0] and "KeyError" in lines[1]
    assert p.stats()["errors"] == 3 and p.stats()["published"] == 2


def test_run_processes_until_stopped():
    p, out, stop = Echo(), [], threading.Event()
    worker = threading.Thread(target=p.run, args=(out.append, stop))
    worker.start()
    p.offer(sample(7))
    deadline = time.monotonic() + 5
    while not out and time.monotonic() < deadline:
        time.sleep(0.005)
    stop.set()
    worker.join(2)
    assert not worker.is_alive() and [m.header.seq for m in out] == [7]


def test_replica_from_flags_else_environment():
    assert replica_of(-1, None, {}) == (0, 1)
    assert replica_of(-1, None, {"VEG_REPLICA": "1", "VEG_REPLICAS": "2"}) == (1, 2)
    assert replica_of(0, 3, {"VEG_REPLICA": "1", "VEG_REPLICAS": "2"}) == (0, 3)  # flags win
    with pytest.raises(ValueError, match="replica 2 of 2"):
        replica_of(-1, None, {"VEG_REPLICA": "2", "VEG_REPLICAS": "2"})
    with pytest.raises(ValueError, match="VEG_REPLICA"):
        replica_of(-1, None, {"VEG_REPLICA": "one"})
    with pytest.raises(ValueError, match="replica 3 of 2"):
        Echo(replica=3, replicas=2)


def test_a_node_processes_the_frames_and_its_stats_join_the_pipelines():
    class Stats:
        def as_dict(self):
            return {"frames": 1}

    class Node:
        stats = Stats()

        def process(self, f):
            return HandKeypoints(header=Header(0, "x", 0), camera=f.header.frame_id)

    class Service(Perception):
        output = HandKeypoints

    p, out = Service(Node()), []
    p.offer(sample(3))
    p.step(out.append)
    assert out[0].header.seq == 3 and out[0].camera == "front"
    assert p.stats() == {**p.counts.as_dict(), "frames": 1} and p.stats()["published"] == 1
    with pytest.raises(NotImplementedError, match="no node"):
        Service().process(frame(0))
