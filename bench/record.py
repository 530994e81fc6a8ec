"""Recorder under load: two 30 Hz 640x480 RGB-D streams plus small perception-sized streams.

1. Live: a ``veg record`` process records what this process publishes for a few seconds;
   the recording is read back and compared with what was sent (``dropped``), and its header
   sequence numbers are checked per key (``gaps``: numbers missing in the file). With
   ``--pause S`` the recorder is stopped (SIGSTOP) for S seconds in the middle of the run,
   as a frozen or swapped-out recorder would be: the loss then shows in both.
2. Capacity: how fast the MCAP writer itself takes the same frames, per compression
   (``write_mb_s`` is that of the default, lz4, with Foxglove views, as the recorder writes by
   default; ``write_mb_s_no_views`` without).

Both run with the Foxglove views on (the default) and off (``--no-views``), one after the other.

    python bench/record.py [--quick] [--seconds S] [--pause S]

Last line: JSON with write_mb_s, dropped, gaps, seconds (and the live stream's MB/s), each also
``*_no_views``. Target: dropped = gaps = 0 in the normal run, views on; with --pause, gaps > 0
(reported, not hidden).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common import keys  # noqa: E402
from common.bus import Bus, BusConfig  # noqa: E402
from common.recording.info import info  # noqa: E402
from common.recording.reader import read  # noqa: E402
from common.recording.sink import McapSink  # noqa: E402
from common.service import tune_malloc  # noqa: E402
from common.messages import CameraCalibration, GroundTruth, Header, RawImage, RGBDFrame, RobotState, encode  # noqa: E402
from common.bus_config import free_port  # noqa: E402

W, H = 640, 480


def camera_like_frame(rng: np.random.Generator, t: int, camera: str) -> RGBDFrame:
    """A frame that compresses like a camera image: smooth shading, texture and sensor noise."""
    yy, xx = np.mgrid[0:H, 0:W]
    base = ((xx + 3 * t) % 256 * 0.5 + yy * 0.2).astype(np.float32)
    color = np.clip(base[..., None] + rng.normal(0, 6, (H, W, 3)), 0, 255).astype(np.uint8)
    depth = (800 + yy * 2 + rng.normal(0, 3, (H, W))).astype(np.uint16)
    K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
    return RGBDFrame(header=Header.now(camera), color=RawImage.of(color, "rgb8"), depth=RawImage.of(depth, "16UC1"), calibration=CameraCalibration.pinhole(K, W, H))


def live(seconds: float, tmp: Path, pause: float = 0.0, views: bool = True) -> dict:
    port = free_port()
    out = tmp / f"live-{'views' if views else 'no-views'}.mcap"
    env = {**os.environ, "VEG_BUS_PORT": str(port), "PYTHONUNBUFFERED": "1", "VEG_LOG": "WARNING"}
    rec = subprocess.Popen([sys.executable, "-m", "common.cli", "record", "--out", str(out), "--views" if views else "--no-views"], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rng = np.random.default_rng(0)
    frames = {cam: [camera_like_frame(rng, t, cam) for t in range(8)] for cam in ("front", "side")}
    sent = 0
    with Bus(BusConfig(port=port)) as bus:
        cams = {cam: bus.publisher(keys.camera_rgbd("robot", cam), RGBDFrame) for cam in frames}
        # Frames go best effort (dropped under congestion, the camera default); small
        # perception outputs go reliable, as the services publish them.
        small = [bus.publisher(keys.stream("robot", s, "front", "detections"), GroundTruth, reliable=True) for s in ("objects", "hands", "descriptors")]
        state = bus.publisher(keys.sim_robot_state("robot"), RobotState, reliable=True)
        if not all(p.wait_matched(30) for p in [state, *cams.values(), *small]):
            raise SystemExit("the recorder did not come up")
        time.sleep(0.5)
        t0 = time.monotonic()
        i = 0
        paused = resumed = False
        while time.monotonic() - t0 < seconds:
            if pause and not paused and time.monotonic() - t0 > (seconds - pause) / 2:
                rec.send_signal(signal.SIGSTOP)
                paused, stopped_at = True, time.monotonic()
            if paused and not resumed and time.monotonic() - stopped_at >= pause:
                rec.send_signal(signal.SIGCONT)
                resumed = True
            due = t0 + i / 30.0
            while (d := due - time.monotonic()) > 0:
                time.sleep(d)
            for cam, pub in cams.items():
                f = frames[cam][i % 8]
                f.header.stamp_ns = time.time_ns()
                pub.publish(f)
            for pub in small:
                pub.publish(GroundTruth(header=Header.now("table"), object_names=["a", "b", "c"], object_poses=rng.normal(size=(3, 7)), keypoint_names=["k"] * 21, keypoints=rng.normal(size=(21, 3))))
            state.publish(RobotState(header=Header.now("table"), t=i, joint_positions=rng.normal(size=7)))
            sent += 2 + len(small) + 1
            i += 1
        elapsed = time.monotonic() - t0
        if paused and not resumed:
            rec.send_signal(signal.SIGCONT)
        time.sleep(0.5)
    rec.send_signal(signal.SIGINT)
    log, _ = rec.communicate(timeout=60)
    got = list(read(out))  # the bus.s channels (read leaves the views out)
    n_views = sum(1 for r in read(out, views=True) if r.key.startswith("/"))
    per_key: dict[str, int] = {}
    for r in got:
        per_key[r.key] = per_key.get(r.key, 0) + 1
    nbytes = sum(len(r.payload) for r in got)
    inf = info(out)
    gaps = {c.key: c.gaps for c in inf.channels if c.gaps}
    return {"sent": sent, "recorded": len(got), "dropped": sent - len(got), "gaps": inf.gaps, "gaps_per_key": gaps, "seconds": elapsed, "stream_mb_s": nbytes / elapsed / 1e6,
            "file_mb": out.stat().st_size / 1e6, "payload_mb": nbytes / 1e6, "per_key": per_key, "views": n_views, "log": log.strip().splitlines()[-3:]}


def capacity(tmp: Path, n: int) -> dict[str, float]:
    """MB/s of frame payload the writer takes, per compression, with views (decoding each frame
    and writing its views, as the recorder does) and without (``<comp>_no_views``)."""
    from common.messages import decode

    rng = np.random.default_rng(1)
    payloads = [encode(camera_like_frame(rng, t, "front")) for t in range(8)]
    enc = RGBDFrame.encoding()
    key = "veg/robot/camera/front/rgbd"
    result = {}
    for views in (True, False):
        for comp in ("none", "lz4", "zstd"):
            name = comp if views else f"{comp}_no_views"
            path = tmp / f"cap-{name}.mcap"
            t0 = time.perf_counter()
            with McapSink(path, compression=comp) as sink:
                for i in range(n):
                    p = payloads[i % 8]
                    sink.write(key, p, enc, time.time_ns())
                    if views:
                        sink.write_views(key, decode(p, RGBDFrame, key=key), time.time_ns())
            secs = time.perf_counter() - t0
            result[name] = n * len(payloads[0]) / secs / 1e6
            result[f"{name}_ratio"] = path.stat().st_size / (n * len(payloads[0]))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="done within 30 s")
    parser.add_argument("--seconds", type=float, default=None, help="length of the live run")
    parser.add_argument("--pause", type=float, default=0.0, help="stop the recorder (SIGSTOP) for this many seconds mid-run")
    args = parser.parse_args()
    tune_malloc()  # as a service process does at start-up
    seconds = args.seconds or (5.0 if args.quick else 30.0)
    if seconds <= 0:
        parser.error("--seconds must be positive")
    if not 0 <= args.pause < seconds:
        parser.error(f"--pause {args.pause}: must be at least 0 and shorter than the run ({seconds:g} s)")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        res = live(seconds, tmp, args.pause)
        bare = live(seconds, tmp, args.pause, views=False)
        cap = capacity(tmp, 60 if args.quick else 300)
    print(f"live, views off: {bare['sent']} sent, {bare['recorded']} recorded, {bare['dropped']} dropped, gaps {bare['gaps']}, "
          f"file {bare['file_mb']:.1f} MB")
    print(f"live, views on: {res['views']} view messages beside the bus's; {res['sent']} messages sent over {res['seconds']:.1f} s, {res['recorded']} recorded, {res['dropped']} dropped; "
          f"{res['stream_mb_s']:.1f} MB/s of payload, file {res['file_mb']:.1f} MB for {res['payload_mb']:.1f} MB")
    print(f"  recorded per key: {res['per_key']} (sent {res['sent'] // 6} on each)")
    print(f"  gaps (sequence numbers missing in the file): {res['gaps']} {res['gaps_per_key'] or ''}"
          + (f"  (recorder stopped for {args.pause:g} s)" if args.pause else ""))
    for line in res["log"]:
        print(f"  recorder: {line}")
    for comp in ("none", "lz4", "zstd"):
        print(f"writer capacity {comp:>4}: {cap[comp]:7.1f} MB/s with views (file/payload {cap[f'{comp}_ratio']:.2f}), "
              f"{cap[comp + '_no_views']:7.1f} MB/s without ({cap[comp + '_no_views_ratio']:.2f})")
    print(json.dumps({"write_mb_s": round(cap["lz4"], 1), "dropped": res["dropped"], "gaps": res["gaps"], "pause_s": args.pause, "seconds": round(res["seconds"], 2),
                      "stream_mb_s": round(res["stream_mb_s"], 1), "write_mb_s_none": round(cap["none"], 1), "write_mb_s_zstd": round(cap["zstd"], 1),
                      "write_mb_s_no_views": round(cap["lz4_no_views"], 1), "dropped_no_views": bare["dropped"], "gaps_no_views": bare["gaps"],
                      "file_mb": round(res["file_mb"], 1), "file_mb_no_views": round(bare["file_mb"], 1), "quick": args.quick}))


if __name__ == "__main__":
    main()
