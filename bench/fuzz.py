"""Fuzzing the services: malformed messages on every key each one reads, while valid traffic flows.

Services, each its own process on a loopback bus: the simulator (robot rig: its action stream and
its step/reset procedures), the hands service (demo rig frames), the graph service (a robot rig's
state and ground-truth detections; a synthetic push demonstration) and the recorder (everything).
Per key, in turn: random bytes, a valid message truncated, another schema's message under this
key's encoding, a field of the wrong type, NaN/inf in arrays, and an array whose header claims a
huge shape. Between bursts a valid probe per service (the same input each time) must give the
same output as before the fuzzing started:

* sim: reset at seed 0 and one fixed step -> the same RobotState (``ee_position``);
* hands: one fixed frame -> the same keypoints (``uv``);
* graph: one fixed (state, detections) pair -> the same ``GraphState.state``;
* recorder: every probe message on a probe key recorded.

A crash is a service process that exited or lost its liveliness token. RSS growth is the sum over
the services of VmRSS after minus before.

    python bench/fuzz.py [--quick] [--per-key N] [--seed S]

Last line: JSON with ``sent``, ``crashes``, ``changed``, ``rss_growth_mb`` (and per service).
Target: crashes 0, changed 0; ``sent`` >= 10,000 in the full run.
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

import msgpack
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common import keys  # noqa: E402
from common.bus import Bus, BusConfig  # noqa: E402
from common.messages import (Action, CameraCalibration, Empty, GraphState, HandKeypoints, Header, ObjectDetection,  # noqa: E402
                             ObjectDetections, RawImage, ResetRequest, RGBDFrame, RobotState, StepRequest, encode)
from common.procedures import SIM  # noqa: E402
from common.bus_config import free_port  # noqa: E402


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


# --------------------------------------------------------------------------- malformed payloads


def mutations(valid: bytes, other: bytes, rng: np.random.Generator) -> list[tuple[str, bytes]]:
    """Malformed variants of ``valid`` (a veg payload): each kind once, drawn afresh per call."""
    m = msgpack.unpackb(valid, raw=False)
    out = [("random bytes", rng.bytes(int(rng.integers(1, 2048)))),
           ("truncated", valid[: int(rng.integers(1, max(len(valid) - 1, 2)))]),
           ("another schema", other),
           ("empty", b"")]
    fields = m.get("fields", {})
    names = sorted(fields)
    if names:
        bad = dict(m, fields=dict(fields))
        bad["fields"][names[int(rng.integers(len(names)))]] = ["a string", 12345, [1, 2, 3], {"x": 1}, None, True][int(rng.integers(6))]
        out.append(("wrong type", msgpack.packb(bad, use_bin_type=True)))
    arrays = [(k, v) for k, v in fields.items() if isinstance(v, dict) and {"dtype", "shape", "data"} <= set(v)]
    if arrays:
        k, v = arrays[int(rng.integers(len(arrays)))]
        if np.dtype(v["dtype"]).kind == "f" and v["data"]:
            a = np.frombuffer(v["data"], v["dtype"]).copy()
            a[rng.integers(0, a.size, size=max(1, a.size // 4))] = rng.choice([np.nan, np.inf, -np.inf])
            nan = dict(m, fields={**fields, k: {**v, "data": a.tobytes()}})
            out.append(("nan/inf", msgpack.packb(nan, use_bin_type=True)))
        huge = dict(m, fields={**fields, k: {**v, "shape": [2**31 - 1] * max(len(v["shape"]), 1)}})
        out.append(("huge shape", msgpack.packb(huge, use_bin_type=True)))
    return out


# --------------------------------------------------------------------------- the services' inputs


def frame(seq: int, stamp: int) -> RGBDFrame:
    rng = np.random.default_rng(7)
    color = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
    depth = np.full((240, 320), 800, np.uint16)
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    pose = np.array([[1.0, 0, 0, 0.0], [0, -1.0, 0, 0.0], [0, 0, -1.0, 0.8], [0, 0, 0, 1]])
    return RGBDFrame(header=Header(stamp, "front_optical", seq), color=RawImage.of(color, "rgb8"), depth=RawImage.of(depth, "16UC1"),
                     calibration=CameraCalibration.pinhole(K, 320, 240, pose))


def robot_state(t: int, stamp: int) -> RobotState:
    return RobotState(header=Header(stamp, "table", t), t=t, joint_positions=np.arange(7) * 0.1, ee_position=np.array([-0.2, 0.0, 0.05]),
                      ee_quaternion=np.array([1.0, 0.0, 0.0, 0.0]), gripper=0.0)


def detections(stamp: int, seq: int) -> ObjectDetections:
    pos = {"block": [-0.1, 0.0, 0.02], "ring": [0.15, 0.0, 0.01]}
    return ObjectDetections(header=Header(stamp, "front_optical", seq), camera="front", model="groundtruth",
                            objects=[ObjectDetection(name=n, score=1.0, centroid=np.array(p)) for n, p in pos.items()])


class Services:
    """The fuzzed services as processes on one bus port."""

    def __init__(self, tmp: Path, port: int):
        from tests.helpers.graph_scenes import demo_graph

        self.env = {**os.environ, "VEG_BUS_PORT": str(port), "VEG_BUS_MODE": "peer", "PYTHONUNBUFFERED": "1", "VEG_LOG": "WARNING",
                    "PYTHONPATH": str(ROOT)}
        demo = tmp / "demo.npz"
        demo_graph().save(demo)
        self.rec = tmp / "fuzz.mcap"
        cmds = {"sim": ["sim", "--rig", "robot-0", "--substeps", "24"],
                "hands": ["hands", "--rig", "demo"],
                "graph": ["graph", "--rig", "robot-1", "--demo", str(demo), "--perception", "groundtruth", "--timeout-s", "0.5"],
                "recorder": ["record", "--out", str(self.rec), "--rigs", "robot-0", "robot-1", "demo", "--no-views"]}
        self.log = tmp / "services.log"
        self._logf = open(self.log, "w")
        self.procs = {name: subprocess.Popen([sys.executable, "-m", "common.cli", *c], cwd=ROOT, env=self.env, stdout=self._logf,
                                             stderr=subprocess.STDOUT) for name, c in cmds.items()}

    def crashed(self, bus: Bus) -> dict[str, str]:
        out = {n: f"exited {p.returncode}" for n, p in self.procs.items() if p.poll() is not None}
        alive = {(t.rig, t.service) for t in bus.alive()}
        for name, token in (("sim", ("robot-0", "sim")), ("hands", ("demo", "hands")), ("graph", ("robot-1", "graph")),
                            ("recorder", None)):
            if name not in out and token is not None and token not in alive:
                out[name] = "no liveliness token"
        return out

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(2)
        for p in self.procs.values():
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
        self._logf.close()


class Probes:
    """The valid inputs whose outputs must not change."""

    def __init__(self, bus: Bus):
        self.bus = bus
        self.hands_out: list[HandKeypoints] = []
        self.graph_out: list[GraphState] = []
        bus.subscribe(keys.hands_keypoints("demo", "front"), HandKeypoints, self.hands_out.append, mode="reliable")
        bus.subscribe(keys.graph_state("robot-1"), GraphState, self.graph_out.append, mode="reliable")
        self.frames = bus.publisher(keys.camera_rgbd("demo", "front"), RGBDFrame, reliable=True)
        self.states = bus.publisher(keys.sim_robot_state("robot-1"), RobotState, reliable=True)
        self.dets = bus.publisher(keys.groundtruth_objects("robot-1", "front"), ObjectDetections, reliable=True)
        self.mark = bus.publisher("veg/robot-0/fuzz/probe", Empty, reliable=True)
        self.seq = 0
        self.marks = 0
        self.flowed = 0

    def sim(self) -> np.ndarray:
        self.bus.call_procedure("robot-0", SIM.reset, ResetRequest(task="push-straight", seed=0), timeout=60)
        s = self.bus.call_procedure("robot-0", SIM.step, StepRequest(u=np.array([0.01, 0.0, 0.0, 0.0])), timeout=60)
        return np.asarray(s.ee_position, float)

    def hands(self, timeout: float = 20.0) -> np.ndarray | None:
        self.seq += 1
        stamp = time.time_ns()
        n = len(self.hands_out)
        self.frames.publish(frame(self.seq, stamp), keep_header=True)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self.hands_out[n:]:
                if m.header.stamp_ns == stamp:
                    return np.asarray(m.uv, float)
            time.sleep(0.01)
        return None

    def graph(self, timeout: float = 10.0) -> np.ndarray | None:
        self.seq += 1
        stamp = time.time_ns()
        n = len(self.graph_out)
        self.states.publish(robot_state(0, stamp), keep_header=True)
        self.dets.publish(detections(stamp, self.seq), keep_header=True)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self.graph_out[n:]:
                if m.header.stamp_ns == stamp:
                    return np.asarray(m.state, float)
            time.sleep(0.01)
        return None

    def flow(self, stop: threading.Event) -> None:
        """Valid traffic while the fuzzing goes on: a frame to the hands service and a (state, detections)
        pair to the graph service every 0.2 s, counted as they come back (``flow_out``)."""
        pubs = (self.bus.publisher(keys.camera_rgbd("demo", "side"), RGBDFrame, reliable=True),)
        while not stop.wait(0.2):
            self.seq += 1
            stamp = time.time_ns()
            self.states.publish(robot_state(0, stamp), keep_header=True)
            self.dets.publish(detections(stamp, self.seq), keep_header=True)
            pubs[0].publish(frame(self.seq, stamp), keep_header=True)
            self.flowed += 1

    def record_mark(self) -> None:
        self.mark.publish(Empty(header=Header.now("fuzz")))
        self.marks += 1

    def all(self) -> dict[str, np.ndarray | None]:
        self.record_mark()
        return {"sim": self.sim(), "hands": self.hands(), "graph": self.graph()}


def same(a, b) -> bool:
    return a is not None and b is not None and a.shape == b.shape and np.allclose(a, b, atol=1e-6, equal_nan=True)


def targets() -> list[tuple[str, str, bytes, bytes, str]]:
    """(service, key, a valid payload, another schema's payload, how: pub or rpc) per fuzzed input."""
    st, det, fr = encode(robot_state(0, 1)), encode(detections(1, 1)), encode(frame(0, 1))
    act, step, reset = encode(Action(u=np.zeros(4))), encode(StepRequest(u=np.zeros(4))), encode(ResetRequest(task="push-straight"))
    return [("sim", keys.sim_action("robot-0"), act, st, "pub"),
            ("sim", SIM.step.key("robot-0"), step, st, "rpc"),
            ("sim", SIM.reset.key("robot-0"), reset, act, "rpc"),
            ("hands", keys.camera_rgbd("demo", "front"), fr, st, "pub"),
            ("graph", keys.sim_robot_state("robot-1"), st, det, "pub"),
            ("graph", keys.groundtruth_objects("robot-1", "front"), det, st, "pub")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="about a minute: fewer messages per key")
    parser.add_argument("--per-key", type=int, default=0, help="malformed messages per key (default 2,000; --quick 150)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    per_key = args.per_key or (150 if args.quick else 2000)
    if per_key < 1:
        parser.error("--per-key must be at least 1")
    rng = np.random.default_rng(args.seed)
    port = free_port()
    t_start = time.monotonic()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        svc = Services(tmp, port)
        try:
            with Bus(BusConfig(port=port)) as bus:
                bus.wait_alive([("robot-0", "sim"), ("demo", "hands"), ("robot-1", "graph"), ("robot", "recorder")], 120)
                probes = Probes(bus)
                time.sleep(1.0)
                for _ in range(3):  # warm-up: first inferences and buffers are not growth
                    base = probes.all()
                if any(v is None for v in base.values()):
                    raise SystemExit(f"a probe got no answer before fuzzing: {[k for k, v in base.items() if v is None]}; see {svc.log}")
                rss0 = {n: rss_mb(p.pid) for n, p in svc.procs.items()}
                stop = threading.Event()
                flowing = threading.Thread(target=probes.flow, args=(stop,), daemon=True)  # valid traffic all along
                flowing.start()
                sent = {n: 0 for n in svc.procs}
                changed = {n: 0 for n in svc.procs}
                kinds: dict[str, int] = {}
                pubs: dict[str, object] = {}
                for service, key, valid, other, how in targets():
                    enc = next(c for c in (Action, StepRequest, ResetRequest, RGBDFrame, RobotState, ObjectDetections)
                               if msgpack.unpackb(valid, raw=False)["schema"] == c.SCHEMA).encoding()
                    for i in range(per_key):
                        variants = mutations(valid, other, rng)
                        kind, payload = variants[int(rng.integers(len(variants)))]
                        kinds[kind] = kinds.get(kind, 0) + 1
                        if how == "pub":
                            pub = pubs.get(key) or pubs.setdefault(key, bus.publisher(key, None, reliable=True))
                            pub.put_raw(payload, enc)
                        else:
                            bus.get_raw(key, payload, enc, timeout=2.0)
                        sent[service] += 1
                        if how == "pub":
                            sent["recorder"] += 1  # it hears every published message too
                        if i % 50 == 49:
                            time.sleep(0.02)  # let valid traffic through between bursts
                    got = probes.all()
                    for name, v in got.items():
                        if not same(v, base[name]):
                            changed[name] += 1
                    print(f"{service:>8} {key}: {per_key} malformed; probes {'unchanged' if all(same(got[n], base[n]) for n in got) else 'CHANGED'}; "
                          f"crashed {svc.crashed(bus) or 'none'}", flush=True)
                stop.set()
                flowing.join(timeout=30)
                time.sleep(1.0)
                crashed = svc.crashed(bus)
                rss1 = {n: rss_mb(p.pid) for n, p in svc.procs.items()}
        finally:
            svc.close()
        from common.recording.reader import read

        recorded_marks = sum(1 for r in read(svc.rec) if r.key == "veg/robot-0/fuzz/probe")
        if recorded_marks != probes.marks:
            changed["recorder"] += probes.marks - recorded_marks
        log_tail = svc.log.read_text().splitlines()[-8:]
    growth = {n: round(rss1[n] - rss0[n], 1) for n in rss0}
    print(f"kinds sent: {kinds}")
    print(f"per service: sent {sent}, changed {changed}, crashed {crashed or 'none'}, RSS growth MB {growth}")
    print(f"recorder: {recorded_marks} of {probes.marks} probe marks recorded; services' last log lines:")
    for line in log_tail:
        print(f"  {line}")
    print(f"valid traffic during the fuzzing: {probes.flowed} (state, detections, frame) sets; graph states out {len(probes.graph_out)}")
    print(json.dumps({"sent": sum(v for n, v in sent.items() if n != "recorder"), "crashes": len(crashed), "changed": sum(changed.values()),
                      "rss_growth_mb": round(sum(growth.values()), 1), "per_service": {n: {"sent": sent[n], "changed": changed[n],
                      "crashed": crashed.get(n, ""), "rss_growth_mb": growth[n]} for n in sent}, "per_key": per_key,
                      "seconds": round(time.monotonic() - t_start, 1), "quick": args.quick}))


if __name__ == "__main__":
    main()
