"""Detectors scaled on their own: the objects service with 1 and 2 replicas, on one host (the loopback
peer bus) and across hosts (network namespaces through ``veg router``, tools/netns.py; skipped with
the reason where they cannot be made).

Per layout, 320x240 RGB-D frames are published at ``--rate`` Hz for ``--seconds`` s to
``veg objects`` copies started with ``--replicas 0`` (they split the frames by membership), and the
detections counted: detections per second, per-frame latency (frame stamp to detection received,
median and p90), and whether every frame was detected exactly once (``missed``: no detection;
``twice``: more than one). The model is the trainer's default U-Net with untrained weights (what it
detects does not matter, only what a detection costs).

    python bench/scale.py [--quick] [--rate HZ] [--seconds S]

Last line JSON: per layout ``det_s``, ``latency_ms_median``/``p90``, ``missed``, ``twice``; and
``speedup`` (2 replicas over 1, same host). Target: ``missed`` = ``twice`` = 0 at a rate one
replica keeps up with; 2 replicas take a rate one does not.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common import keys  # noqa: E402
from common.bus import Bus, BusConfig  # noqa: E402
from common.messages import CameraCalibration, Header, ObjectDetections, RawImage, RGBDFrame  # noqa: E402
from common.bus_config import free_port  # noqa: E402
from tools import netns  # noqa: E402
from tools.procs import stop_all  # noqa: E402

W, H = 320, 240


def model(folder: Path) -> Path:
    from common.training import save_model
    from services.objects.config import UNetSettings
    from services.objects.detector import UNet

    settings = UNetSettings(n_objects=2)
    return save_model(folder / "m.pt", UNet(settings), settings, meta={"names": ["a", "b"], "depth_offset_m": {"a": 0.01, "b": 0.01}})


def frame(seq: int, rng: np.random.Generator) -> RGBDFrame:
    color = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    depth = np.full((H, W), 800, np.uint16)
    K = np.array([[300.0, 0, W / 2], [0, 300.0, H / 2], [0, 0, 1]])
    return RGBDFrame(header=Header(time.time_ns(), "front_optical", seq), color=RawImage.of(color, "rgb8"), depth=RawImage.of(depth, "16UC1"),
                     calibration=CameraCalibration.pinhole(K, W, H))


def run(layout: str, replicas: int, m: Path, rate: float, seconds: float, tmp: Path) -> dict:
    """One layout: ``same-host`` (peer bus on loopback) or ``across-hosts`` (namespaces, router)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("VEG_BUS_")} | {"PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT),
                                                                                  "VEG_LOG": "WARNING"}
    procs: list[subprocess.Popen] = []
    hosts = None
    try:
        if layout == "same-host":
            port = free_port()
            bus_args = ["--bus-port", str(port)]
            mine = BusConfig(port=port)

            def wrap(_ns, argv):
                return argv
        else:
            hosts = netns.Hosts(f"vsc{os.getpid() % 100000}")
            bus_args = ["--mode", "client", "--connect", netns.ROUTER_TO_PERCEPTION]
            mine = BusConfig(mode="client", connect=(netns.ROUTER_TO_CONTROL,), router_wait_s=30)
            procs.append(subprocess.Popen(hosts.cmd(hosts.r, sys.executable, "-m", "common.cli", "router", "--listen", netns.ROUTER_TO_PERCEPTION,
                                                    "--listen", netns.ROUTER_TO_CONTROL), cwd=ROOT, env=env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))

            def wrap(ns, argv):
                return hosts.cmd(ns, *argv)
        log = open(tmp / f"{layout}-{replicas}.log", "w")
        for _ in range(replicas):
            argv = [sys.executable, "-m", "common.cli", "objects", "--rig", "robot", "--model", str(m), "--replicas", "0", *bus_args]
            procs.append(subprocess.Popen(wrap(hosts.p if hosts else None, argv), cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT))
        if hosts is not None:  # this process is the control host: it joins from there
            return _measure_in(hosts, layout, replicas, rate, seconds, tmp, env)
        return _measure(mine, replicas, rate, seconds)
    finally:
        stop_all(procs)
        if hosts is not None:
            hosts.close()


def _measure(config: BusConfig, replicas: int, rate: float, seconds: float) -> dict:
    got: dict[int, list[float]] = {}
    lock = threading.Lock()

    def on(msg: ObjectDetections) -> None:
        now = time.time_ns()
        with lock:
            got.setdefault(msg.header.seq, []).append((now - msg.header.stamp_ns) / 1e6)

    with Bus(config) as bus:
        bus.subscribe(keys.objects_detections("robot", "front"), ObjectDetections, on, mode="reliable")
        deadline = time.monotonic() + 120
        while sum(t.service == "objects" for t in bus.alive("robot", timeout=0.5)) < replicas:
            if time.monotonic() > deadline:
                raise SystemExit(f"{replicas} objects replicas did not come up")
        time.sleep(2.0)  # each copy has seen the others' tokens (membership)
        pub = bus.publisher(keys.camera_rgbd("robot", "front"), RGBDFrame, reliable=True)
        pub.wait_matched(30)
        rng = np.random.default_rng(0)
        frames = [frame(i, rng) for i in range(16)]
        n = int(rate * seconds)
        t0 = time.monotonic()
        for i in range(n):
            while (d := t0 + i / rate - time.monotonic()) > 0:
                time.sleep(d)
            f = frames[i % 16]
            f.header = Header(time.time_ns(), "front_optical", i)
            pub.publish(f, keep_header=True)
        sent_s = time.monotonic() - t0
        time.sleep(2.0)
        with lock:
            seqs = dict(got)
    lat = [v[0] for v in seqs.values()]
    return {"replicas": replicas, "sent": n, "rate_hz": rate, "det_s": round(len(seqs) / sent_s, 1),
            "latency_ms_median": round(float(np.median(lat)), 1) if lat else None,
            "latency_ms_p90": round(float(np.percentile(lat, 90)), 1) if lat else None,
            "missed": n - len(seqs), "twice": sum(len(v) > 1 for v in seqs.values())}


def _measure_in(hosts, layout: str, replicas: int, rate: float, seconds: float, tmp: Path, env: dict) -> dict:
    """The measuring side run inside the control namespace (a child process: this one stays outside)."""
    code = ("import json, sys; sys.path.insert(0, sys.argv[1]); from bench.scale import _measure; from common.bus import BusConfig; "
            "from tools import netns; print(json.dumps(_measure(BusConfig(mode='client', connect=(netns.ROUTER_TO_CONTROL,), router_wait_s=30), "
            "int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]))))")
    r = subprocess.run(hosts.cmd(hosts.c, sys.executable, "-c", code, str(ROOT), str(replicas), str(rate), str(seconds)), cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=600)
    if r.returncode:
        raise SystemExit(f"{layout}: the measuring side failed: {r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="5 s per layout")
    parser.add_argument("--rate", type=float, default=0.0, help="frames per second published (default 40: above what one replica keeps up with here)")
    parser.add_argument("--seconds", type=float, default=0.0, help="seconds of frames per layout (default 15; --quick 5)")
    args = parser.parse_args()
    rate = args.rate or 40.0
    seconds = args.seconds or (5.0 if args.quick else 15.0)
    if rate <= 0 or seconds <= 0:
        parser.error("--rate and --seconds must be positive")
    results: dict[str, dict] = {}
    skipped = netns.unavailable()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        m = model(tmp)
        for layout in ("same-host", "across-hosts"):
            if layout == "across-hosts" and skipped:
                print(f"{layout}: skipped ({skipped})")
                continue
            for replicas in (1, 2):
                r = run(layout, replicas, m, rate, seconds, tmp)
                results[f"{layout}/{replicas}"] = r
                print(f"{layout:>12}, {replicas} replica{'s' if replicas > 1 else ' '}: {r['det_s']:6.1f} detections/s of {rate:g} frames/s, "
                      f"latency median {r['latency_ms_median']} ms p90 {r['latency_ms_p90']} ms, missed {r['missed']}, twice {r['twice']}", flush=True)
    one, two = results.get("same-host/1"), results.get("same-host/2")
    speedup = round(two["det_s"] / one["det_s"], 2) if one and two and one["det_s"] else None
    print(f"2 replicas / 1, same host: {speedup}x (2 cores, the publisher and this process beside them)")
    print(json.dumps({"layouts": results, "speedup": speedup, "rate_hz": rate, "seconds": seconds,
                      "across_hosts": "skipped: " + skipped if skipped else "run", "twice": sum(r["twice"] for r in results.values()),
                      "quick": args.quick}))


if __name__ == "__main__":
    main()
