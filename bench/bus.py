"""Bus throughput and latency: 640x480 RGB + 640x480 uint16 depth between two processes.

Runs, in one go and on the same pair of processes' setup:
  * veg: the project's Publisher -> Subscription with the RGBDFrame codec (encode, decode);
  * raw: Zenoh ``put`` of the same 1,536,000 pixel bytes to a plain callback subscriber;
each at full rate (the publisher blocks on congestion, so the rate is what the pair
sustains) and at 30 Hz (the frame default: best effort, dropped on congestion).
Latency is one-way (same clock), send stamp to the subscriber handing over the message.

    python bench/bus.py [--quick]

Last line: JSON with veg_fps, raw_fps, ratio (veg/raw at full rate, the median of the rounds'), p99_ms (veg at 30 Hz),
lost (veg at 30 Hz). Targets: ratio >= 0.8, lost = 0, p99_ms < 10. Also the CPU time per frame at
full rate of both processes together (publisher + subscriber, all their threads), veg_cpu_us and
raw_cpu_us, and cpu_ratio (raw/veg, the median of the rounds'): on a loaded machine frame rates
swing with what else runs, CPU time per frame much less.
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.bus import Bus, BusConfig  # noqa: E402
from common.service import tune_malloc  # noqa: E402
from common.messages import CameraCalibration, Header, RawImage, RGBDFrame, RobotState  # noqa: E402
from common.bus_config import free_port  # noqa: E402

W, H = 640, 480
KEY = "veg/bench/camera/front/rgbd"
END = "veg/bench/ctl/end"


def make_frame(rng: np.random.Generator) -> RGBDFrame:
    color = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    depth = rng.integers(0, 4000, (H, W), dtype=np.uint16)
    K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
    return RGBDFrame(header=Header.now("front"), color=RawImage.of(color, "rgb8"), depth=RawImage.of(depth, "16UC1"), calibration=CameraCalibration.pinhole(K, W, H))


# --------------------------------------------------------------------------- subscriber process


def run_subscriber(kind: str, port: int) -> None:
    import zenoh

    lat: list[float] = []
    seqs: list[int] = []
    first_last = [0.0, 0.0]
    done = threading.Event()
    mb = [0]

    cpu = [0.0, 0.0]

    def note(send_ns: int, seq: int, nbytes: int) -> None:
        now = time.time_ns()
        if not seqs:
            first_last[0], cpu[0] = time.monotonic(), time.process_time()
        first_last[1], cpu[1] = time.monotonic(), time.process_time()
        lat.append((now - send_ns) / 1e6)
        seqs.append(seq)
        mb[0] += nbytes

    with Bus(BusConfig(port=port)) as bus:
        if kind == "veg":
            bus.subscribe(KEY, RGBDFrame, lambda f: note(f.header.stamp_ns, f.header.seq, f.color.data.nbytes + f.depth.data.nbytes), mode="reliable", capacity=64)
        else:
            def raw(sample: zenoh.Sample) -> None:
                data = sample.payload.to_bytes()
                send_ns, seq = struct.unpack_from("<qq", data)
                note(send_ns, seq, len(data) - 16)

            bus.session.declare_subscriber(KEY, raw)
        bus.subscribe(END, RobotState, lambda m: done.set(), mode="reliable")
        print("ready", flush=True)
        done.wait(120)
        time.sleep(0.3)
    span = max(first_last[1] - first_last[0], 1e-9)
    a = np.array(lat) if lat else np.array([np.nan])
    print(json.dumps({"received": len(seqs), "fps": (len(seqs) - 1) / span if len(seqs) > 1 else 0.0, "mb_s": mb[0] / span / 1e6,
                      "p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)), "max_seq": max(seqs) if seqs else -1,
                      "sub_cpu_us": (cpu[1] - cpu[0]) / (len(seqs) - 1) * 1e6 if len(seqs) > 1 else float("nan")}), flush=True)


# --------------------------------------------------------------------------- publisher side


def run_case(kind: str, n: int, rate: float | None, port: int) -> dict:
    import zenoh

    child = subprocess.Popen([sys.executable, __file__, "--role", "sub", "--kind", kind, "--port", str(port)], stdout=subprocess.PIPE, text=True,
                             env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert child.stdout is not None
    assert child.stdout.readline().strip() == "ready"
    rng = np.random.default_rng(0)
    frame = make_frame(rng)
    pixels = frame.color.data.tobytes() + frame.depth.data.tobytes()
    reliable = rate is None
    with Bus(BusConfig(port=port)) as bus:
        end = bus.publisher(END, RobotState, reliable=True)
        if kind == "veg":
            pub = bus.publisher(KEY, RGBDFrame, reliable=reliable, block=reliable)
            pub.wait_matched(20)
        else:
            zpub = bus.session.declare_publisher(
                KEY, congestion_control=zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP,
                reliability=zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT, express=not reliable)
            while not zpub.matching_status.matching:
                time.sleep(0.01)
        end.wait_matched(20)
        time.sleep(0.3)
        t0, cpu0 = time.monotonic(), time.process_time()
        for i in range(n):
            if rate:
                due = t0 + i / rate
                while (d := due - time.monotonic()) > 0:
                    time.sleep(d)
            if kind == "veg":
                frame.header.stamp_ns = time.time_ns()
                pub.publish(frame)
            else:
                zpub.put(struct.pack("<qq", time.time_ns(), i) + pixels)
        send_s, pub_cpu_s = time.monotonic() - t0, time.process_time() - cpu0
        time.sleep(0.5)
        end.publish(RobotState())
        out, _ = child.communicate(timeout=60)
    res = json.loads(out.strip().splitlines()[-1])
    res.update(kind=kind, sent=n, rate="full" if rate is None else f"{rate:g} Hz", lost=n - res["received"], send_fps=n / send_s,
               pub_cpu_us=pub_cpu_s / n * 1e6)
    return res


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small counts, done within 30 s")
    parser.add_argument("--role", default="pub", help=argparse.SUPPRESS)
    parser.add_argument("--kind", default="veg", help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    tune_malloc()  # as a service process does at start-up
    if args.role == "sub":
        run_subscriber(args.kind, args.port)
        return
    # Interleaved rounds, medians: these machines are noisy, so raw and veg are measured side by side.
    rounds, n_full = (3, 400) if args.quick else (5, 2000)
    n_30 = 60 if args.quick else 300
    full: dict[str, list[dict]] = {"raw": [], "veg": []}
    for r in range(rounds):
        for kind in ("raw", "veg") if r % 2 == 0 else ("veg", "raw"):
            full[kind].append(run_case(kind, n_full, None, free_port()))
    at30 = {kind: run_case(kind, n_30, 30.0, free_port()) for kind in ("raw", "veg")}
    print(f"{'case':<6} {'rate':>8} {'sent':>6} {'recv':>6} {'lost':>5} {'fps':>8} {'MB/s':>8} {'p50 ms':>8} {'p99 ms':>8} {'pub us/f':>9} {'sub us/f':>9}")
    for r in [x for pair in zip(full["raw"], full["veg"]) for x in pair] + [at30["raw"], at30["veg"]]:
        print(f"{r['kind']:<6} {r['rate']:>8} {r['sent']:>6} {r['received']:>6} {r['lost']:>5} {r['fps']:>8.0f} {r['mb_s']:>8.0f} {r['p50_ms']:>8.2f} {r['p99_ms']:>8.2f} {r['pub_cpu_us']:>9.0f} {r['sub_cpu_us']:>9.0f}")
    veg_fps = float(np.median([r["fps"] for r in full["veg"]]))
    raw_fps = float(np.median([r["fps"] for r in full["raw"]]))
    ratios = [v["fps"] / w["fps"] for v, w in zip(full["veg"], full["raw"])]
    cpu = {kind: [r["pub_cpu_us"] + r["sub_cpu_us"] for r in full[kind]] for kind in full}
    cpu_ratios = [w / v for v, w in zip(cpu["veg"], cpu["raw"])]
    print(f"median full-rate fps: veg {veg_fps:.0f}, raw {raw_fps:.0f}; per-round ratios {', '.join(f'{x:.2f}' for x in ratios)}")
    print(f"CPU per frame, publisher + subscriber: veg {np.median(cpu['veg']):.0f} us, raw {np.median(cpu['raw']):.0f} us; "
          f"per-round raw/veg {', '.join(f'{x:.2f}' for x in cpu_ratios)}")
    print(json.dumps({"veg_fps": round(veg_fps, 1), "raw_fps": round(raw_fps, 1), "ratio": round(float(np.median(ratios)), 3),
                      "p99_ms": round(at30["veg"]["p99_ms"], 3), "lost": at30["veg"]["lost"], "raw_p99_ms": round(at30["raw"]["p99_ms"], 3),
                      "veg_cpu_us": round(float(np.median(cpu["veg"])), 1), "raw_cpu_us": round(float(np.median(cpu["raw"])), 1),
                      "cpu_ratio": round(float(np.median(cpu_ratios)), 3), "bytes": W * H * 3 + W * H * 2, "quick": args.quick}))

if __name__ == "__main__":
    main()
