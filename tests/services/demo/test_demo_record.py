"""``veg demo record``: the simulated hand's demonstration, recorded by separate processes."""

import json
import os
import signal
from pathlib import Path

import cv2
import pytest

from common import keys
from common.messages import RGBDFrame, decode, encode
from common.recording.header import read_seq
from common.recording.info import info
from common.recording.reader import read
from common.recording.sink import McapSink
from tests.conftest import wait_for


@pytest.mark.process
def test_demo_record_writes_frames_calibration_ground_truth_and_preview(procs, tmp_path):
    out, png = tmp_path / "demo.mcap", tmp_path / "demo.png"
    r = procs.run_veg("demo", "record", "--task", "push-straight", "--seed", "1", "--out", str(out), "--preview", str(png), timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "demonstration succeeded" in r.stdout
    recs = list(read(out))
    front = [decode(x.payload, RGBDFrame, key=x.key) for x in recs if x.key == keys.camera_rgbd("demo", "front")]
    assert len(front) == 31 and all(f.calibration.K[0, 0] > 100 for f in front)
    assert any(x.key == keys.sim_ground_truth("demo") for x in recs)
    meta = info(out).metadata["veg.run"]
    assert meta["task"] == "push-straight" and json.loads(meta["ground_truth_keys"]) == [keys.sim_ground_truth("demo")]
    sheet = cv2.imread(str(png))
    assert sheet.shape == (240, 3 * 320, 3)


@pytest.mark.unit
def test_bad_variation_fails_before_any_process(veg, tmp_path):
    r = veg("demo", "record", "--task", "push-straight", "--out", str(tmp_path / "d.mcap"), "--set", "clutter=99")
    assert r.returncode == 2 and "clutter" in r.stderr
    assert not (tmp_path / "d.mcap").exists()


# A transport that drops a non-blocking put (the sim's frames) after 2 ms without a free batch, not
# 50 (the default). This is how the sim's first frame is lost under CPU load (2 fresh-clone runs
# failed so: gaps 1, missed 0; here the trace of zenoh_transport::common::pipeline says "dropped
# because it's over the deadline"), and zenoh.ext, which takes the first sample it gets as the
# publisher's start, neither recovered nor counted it.
# With this config the first frame was dropped in 21 of 95 runs (not received live; more often under
# load), which ended LOST before the fetch (7 of 7) and were recorded whole after it (14 of 14). The
# sim now publishes blocking while recording (--block-streams): this transport drops none of its
# messages, so the recorder has none to fetch.
DROPPY = "{transport: {link: {tx: {queue: {congestion_control: {drop: {wait_before_drop: 100, max_wait_before_drop_fragments: 2000}}}}}}}"


@pytest.mark.process
def test_demo_record_fps_is_a_video_with_step_aligned_frames(procs, tmp_path, monkeypatch):
    """Every frame recorded, also over a transport that drops droppable puts at the slightest
    congestion: the sim's are blocking while recording, so each frame arrives live, none fetched
    from the sim's history (before the fetch: LOST, exit 4, whenever the first frame was dropped)."""
    from common.messages import Episode

    (tmp_path / "droppy.json5").write_text(DROPPY)
    monkeypatch.setenv("ZENOH_CONFIG", str(tmp_path / "droppy.json5"))
    out = tmp_path / "pour.mcap"
    r = procs.run_veg("demo", "record", "--task", "pour", "--fps", "25", "--cameras", "front", "--out", str(out), timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    recs = list(read(out))
    reset = next(decode(x.payload, Episode) for x in recs if x.key == keys.sim_episode("demo"))
    front = [decode(x.payload, RGBDFrame, key=x.key) for x in recs if x.key == keys.camera_rgbd("demo", "front")]
    rel = [f.header.stamp_ns - reset.header.stamp_ns for f in front]
    assert reset.fps == 25.0 and len(front) == 20 * 10 + 1  # 20 steps of 0.4 s at 25 fps, plus t = 0
    assert [s // 400_000_000 for s in rel if s % 400_000_000 == 0] == list(range(21))
    assert "recorded every message the simulator published" in r.stdout and "LOST" not in r.stdout
    stats = info(out).metadata["veg.recorder.stats"]
    assert (stats["fetched"], stats["gaps"], stats["missed"], stats["dropped"]) == ("0", "0", "0", "0"), stats


# The sim's transport starved as CPU load starves it, here every time: one send batch per priority
# and no wait for a free one. A 0.4 MB frame travels in 7 fragments of 64 KB, so a droppable put
# of it cannot get through (0 of 50 frames did, in a scratch run of two sessions); a blocking one
# waits for the batch to go and loses none (50 of 50).
STARVED = ("{transport: {link: {tx: {queue: {size: {data: 1}, "
           "congestion_control: {drop: {wait_before_drop: 0, max_wait_before_drop_fragments: 0}}}}}}}")


@pytest.mark.process
def test_demo_record_loses_no_first_frame_on_a_starved_transport(procs, tmp_path):
    """The cause of the lost first frame: the sim's droppable put, dropped when no send batch comes
    free in time (under load; here always). Recording, the sim publishes blocking, so every message
    arrives as it is sent: the recorder fetches none from the sim's history, and none is missing.
    Without --block-streams the first frame was lost on the way in 10 of 10 runs (fetched back from
    the history in 7, missing from the file in 3)."""
    (tmp_path / "starved.json5").write_text(STARVED)
    out = tmp_path / "pour.mcap"
    r = procs.run_veg("demo", "record", "--task", "pour", "--cameras", "front", "--out", str(out),
                      "--sim-args", f"--zenoh-config {tmp_path / 'starved.json5'}", timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert "recorded every message the simulator published" in r.stdout and "LOST" not in r.stdout, r.stdout
    key = keys.camera_rgbd("demo", "front")
    front = [decode(x.payload, RGBDFrame, key=x.key) for x in read(out, [key])]
    assert [f.header.seq for f in front] == list(range(21))  # 20 steps and the reset, the first one too
    stats = info(out).metadata["veg.recorder.stats"]
    assert (stats["fetched"], stats["missed"], stats["gaps"], stats["dropped"]) == ("0", "0", "0", "0"), stats


@pytest.mark.unit
def test_a_recording_that_lacks_published_messages_is_reported(tmp_path):
    """The defect: 200 of 201 frames recorded and nothing said so (a frame lost first or last has no
    gap before it). Lose the first frame and the last of 201, as on the way to the recorder."""
    from common.messages import Header
    from services.demo.record import losses
    from tests.helpers.publish_frames import frame

    key = keys.camera_rgbd("demo", "front")
    out = tmp_path / "lossy.mcap"
    with McapSink(out, metadata={"veg.recorder": {"from_start": "true"}}) as sink:
        for seq in range(1, 200):
            f = frame(seq)
            f.header = Header(stamp_ns=10**9 + seq, frame_id="front", seq=seq)
            sink.write(key, encode(f), RGBDFrame.encoding(), 10**9 + seq)
    lost = losses(out, {key: 201})
    assert len(lost) == 1 and f"{key}: 199 of 201 published messages" in lost[0], lost
    assert info(out).gaps == 1  # the first, counted from seq 0; the last only the published count shows
    assert losses(out, {key: 199}) == []


@pytest.mark.unit
def test_bad_fps_fails_before_any_process(veg, tmp_path):
    r = veg("demo", "record", "--task", "pour", "--fps", "-3", "--out", str(tmp_path / "d.mcap"))
    assert r.returncode == 2 and "--fps" in r.stderr


LONG_LEASE = "{transport: {link: {tx: {lease: 120000}}}}"  # ms: longer than the test's pause (at most 60 s)


def _recorder_pid(out: Path) -> int | None:
    for d in Path("/proc").iterdir():
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"services.recorder" in argv and str(out).encode() in argv:
            return int(d.name)
    return None


@pytest.mark.process
def test_demo_record_reports_frames_lost_on_the_way(procs, tmp_path, monkeypatch):
    """Perform the loss: SIGSTOP the demo's recorder while the sim streams 0.4 MB frames, until 130
    more of the 201 went out (watched by a subscriber of this test, so however slowly a loaded
    machine renders): more than the link's buffers (loopback TCP grows to ~36 MB: 40 frames in a
    pause were seen all delivered) and the frames' history of 8 hold. The run says so: LOST,
    exit 4, counting every frame; the file's stats count those a later frame shows missing.

    Every process runs with a lease (LONG_LEASE) longer than the pause: the loss is the sim's
    blocking put closing the stopped recorder's link (wait_before_close, 5 s). With Zenoh's 10 s
    lease, the pause under load (10-60 s) also expired the recorder at `veg demo`, and in 4 of 10
    loaded runs `veg demo`'s own link to the sim then went silent (its query never reached the
    sim; the sim expired it 10 s later) until the recorder was continued, once for good: the test
    failed with "no reply from veg/demo/@rpc/sim/status within 120 s" (1 of 3 fresh-clone CI runs).
    With the long lease: 10 of 10 loaded runs, none stalled (README, "The bus")."""
    from common.bus import Bus, BusConfig

    (tmp_path / "lease.json5").write_text(LONG_LEASE)
    monkeypatch.setenv("ZENOH_CONFIG", str(tmp_path / "lease.json5"))
    out = tmp_path / "lossy.mcap"
    key = keys.camera_rgbd("demo", "front")
    with Bus(BusConfig(port=procs.port, config_file=str(tmp_path / "lease.json5"))) as bus:
        watch = bus.subscribe(key, None, lambda _s: None, mode="latest", history=False)
        demo = procs.veg("demo", "record", "--task", "pour", "--fps", "25", "--cameras", "front", "--out", str(out))
        assert wait_for(lambda: watch.stats.received >= 3, timeout=120), "no frames published"
        pid = _recorder_pid(out)
        assert pid is not None
        os.kill(pid, signal.SIGSTOP)
        try:
            before = watch.stats.received  # (this test's own link may drop some: then more went out)
            wait_for(lambda: watch.stats.received >= before + 130, timeout=60)
        finally:
            os.kill(pid, signal.SIGCONT)
        text = demo.communicate(timeout=300)[0]
    seqs = [read_seq(r.payload) for r in read(out, [key])]
    got = len(seqs)
    assert demo.returncode == 4, text[-3000:]
    assert f"LOST: {key}: {got} of 201 published messages" in text and got < 201, text[-3000:]
    stats = info(out).metadata["veg.recorder.stats"]
    print(f"recorded {got} of 201 frames (last seq {max(seqs)}); recorder stats {stats}")
    # The run counts every lost frame (LOST, above, against what the sim says it published); the
    # recorder counts those a later frame shows missing. Streams block while recording, so a pause
    # that outlasts the blocking closes the recorder's link and can end with no frame after it: then
    # the loss is the tail, which only the run's count sees.
    before_last = max(seqs) + 1 - got
    # the seqs in the order written, to tell a repeat from a gap (seen once at load 8: 60 frames, 0-59, 1 gap counted)
    assert json.loads(stats["gaps_by_key"]).get(key, 0) == before_last, (stats, seqs)
    assert (int(stats["missed"]) > 0) == (before_last > 0), stats


@pytest.mark.process
def test_a_second_demo_record_on_a_bus_whose_demo_rig_is_taken_is_refused_before_any_work(procs, tmp_path):
    """Seen: two runs on one bus, each recording its demonstration at once: one recorded the other's
    hand pushing the square block into its own file."""
    sim = procs.veg("sim", "--rig", "demo")
    assert wait_for(lambda: procs.run_veg("list", timeout=30).stdout.count("sim") >= 1, timeout=60)
    r = procs.run_veg("demo", "record", "--task", "push-straight", "--out", str(tmp_path / "d.mcap"), timeout=120)
    assert r.returncode == 2 and "already has services on the demo rig: sim" in r.stderr, r.stderr[-2000:]
    assert not (tmp_path / "d.mcap").exists()
    sim.send_signal(signal.SIGINT)
    assert sim.wait(timeout=30) == 0
