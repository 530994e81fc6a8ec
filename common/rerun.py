"""``veg rerun IN.mcap --services objects,hands --out OUT.mcap``: a recording's frames through live
perception services again, their outputs recorded beside the originals; ``--check`` compares them.
``--services objects,graph --demo D.npz``: the graph too, the recorded robot state of each frame's
step sent with it (a run's ``final_rollouts.mcap`` against its ``imitation_demo.npz``).

The services run as their own processes (``veg objects``, ``veg hands``, ``veg descriptors``) on a
bus of this command's own (a free loopback port: nothing else hears the replay). The recording's
frames (``veg/<rig>/camera/<camera>/rgbd``) go out in log-time order one at a time: the next frame
is sent once every service has answered the last (matched by the frame's stamp and seq), so no
frame is skipped however slow a model is; ``--paced`` sends them at the recording's pace instead
(a detector slower than the camera then skips frames, counted as ``unanswered``). OUT holds every
message of IN (views left out) and each new output on ``@rerun/<key>`` at its frame's log time.

``--check``: each new output against the recorded one of the same key and frame (decoded, compared
field by field; arrays to ``--rtol``/``--atol``); differences are printed, and the exit status is 1
when any differ or are missing (0: identical, as the same model must give).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np

from common import keys

RERUN = "@rerun/"  # topic prefix of the re-run outputs in OUT
PERCEPTION = ("objects", "hands", "descriptors")
SERVICES = (*PERCEPTION, "graph")  # graph: the recording's robot states go out with their frames, and it joins them with objects'


def out_key(service: str, rig: str, camera: str) -> str:
    if service == "graph":
        return keys.graph_state(rig)
    return {"objects": keys.objects_detections, "hands": keys.hands_keypoints, "descriptors": keys.descriptors_image}[service](rig, camera)


def robot_states(path: str, rigs) -> dict[tuple[str, int], tuple[bytes, str]]:
    """(rig, header stamp) -> the recorded robot state (payload, encoding): what the graph joins a frame with."""
    from common.recording.header import read_header
    from common.recording.reader import read

    out = {}
    for r in read(path, topics=[keys.sim_robot_state(rig) for rig in rigs]):
        out[(r.key.split("/")[1], int(read_header(r.payload).get("stamp_ns", 0)))] = (r.payload, r.encoding)
    return out


def frames_of(path: str, camera: str) -> dict[str, int]:
    """rig -> number of frames of ``camera`` in the recording."""
    from common.recording.reader import channels, read

    rigs = {k.split("/")[1]: 0 for k, s in channels(path) if k.count("/") == 4 and k.endswith(f"/camera/{camera}/rgbd") and s == "veg.RGBDFrame"}
    if not rigs:
        return {}
    for r in read(path, topics=[keys.camera_rgbd(rig, camera) for rig in rigs]):
        rigs[r.key.split("/")[1]] += 1
    return rigs


def differences(a, b, rtol: float, atol: float, path: str = "") -> list[str]:
    """Where two decoded messages (or parts) differ, as ``field: old -> new`` lines."""
    if dataclasses.is_dataclass(a) and dataclasses.is_dataclass(b):
        out = []
        for f in dataclasses.fields(a):
            if f.name == "header" or f.name.endswith("_ms"):  # timing is no result
                continue
            out += differences(getattr(a, f.name), getattr(b, f.name), rtol, atol, f"{path}.{f.name}" if path else f.name)
        return out
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape:
            return [f"{path}: shape {a.shape} -> {b.shape}"]
        if a.dtype.kind in "fc" or b.dtype.kind in "fc":
            bad = ~np.isclose(a.astype(float), b.astype(float), rtol=rtol, atol=atol, equal_nan=True)
        else:
            bad = a != b
        return [f"{path}: {int(bad.sum())} of {a.size} values differ (largest {float(np.max(np.abs(a.astype(float) - b.astype(float))[bad])):.3g})"] \
            if bad.any() else []
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return [f"{path}: {len(a)} items -> {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, rtol, atol, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float):
        return [] if np.isclose(a, b, rtol=rtol, atol=atol, equal_nan=True) else [f"{path}: {a!r} -> {b!r}"]
    return [] if a == b else [f"{path}: {a!r} -> {b!r}"]


def rerun(src: str, out: str, services: list[str], camera: str, extra: dict[str, list[str]], paced: bool, timeout_s: float,
          progress: bool = False) -> dict:
    """Run the recording's frames through the services; returns the counts (and writes ``out``)."""
    from common.bus import Bus, BusConfig
    from common.launcher import build_children, launched
    from common.recording.reader import read
    from common.recording.sink import McapSink
    from common.recording.info import read_metadata
    from common.recording.reader import cut_off

    rigs = {r: n for r, n in frames_of(src, camera).items() if n}
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    bus_config = BusConfig(port=port)
    specs = [f"{svc}@{rig}" for rig in rigs for svc in services]
    children = build_children(specs, {f"{svc}@{rig}": [*extra.get(svc, []), "--camera", camera] for rig in rigs for svc in services}, bus_config)
    counts = {"frames": 0, "outputs": 0, "unanswered": 0}
    answers: dict[tuple[str, int, int], object] = {}
    cond = threading.Condition()
    meta = read_metadata(Path(src), not cut_off(src))
    meta["veg.rerun"] = {"from": str(src), "services": ",".join(services), "camera": camera, "paced": str(paced).lower()}
    with McapSink(out, metadata=meta) as sink, launched(children, max_restarts=0, stop_all_on_failure=True, out=sys.stderr) as launcher, \
            Bus(bus_config) as bus:
        def on(sample) -> None:
            from common.recording.header import read_header

            h = read_header(sample.payload)
            with cond:
                sink.write(RERUN + sample.key, sample.payload, sample.encoding, current[0])
                answers[(sample.key, int(h.get("stamp_ns", 0)), int(h.get("seq", -1)))] = True
                counts["outputs"] += 1
                cond.notify_all()

        current = [0]
        for rig in rigs:
            for svc in services:
                bus.subscribe(out_key(svc, rig, camera), None, on, mode="reliable", history=False)
        bus.wait_alive([(rig, svc) for rig in rigs for svc in services], 120, failed=launcher.failure)
        pubs = {rig: bus.publisher(keys.camera_rgbd(rig, camera), None, reliable=True) for rig in rigs}
        states, state_pubs = {}, {}
        if "graph" in services:
            states = robot_states(src, rigs)
            state_pubs = {rig: bus.publisher(keys.sim_robot_state(rig), None, reliable=True) for rig in rigs}
        for p in [*pubs.values(), *state_pubs.values()]:
            p.wait_matched(30)
        time.sleep(0.5)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=sum(rigs.values()), desc="rerun", unit=" frame", file=sys.stderr)
        t0_log, t0 = None, time.monotonic()
        for rec in read(src):
            with cond:
                sink.write(rec.key, rec.payload, rec.encoding, rec.log_time_ns, rec.publish_time_ns)
            rig = rec.key.split("/")[1] if rec.key.count("/") >= 2 else ""
            if rig not in pubs or rec.key != keys.camera_rgbd(rig, camera):
                continue
            from common.recording.header import read_header

            h = read_header(rec.payload)
            stamp, seq = int(h.get("stamp_ns", 0)), int(h.get("seq", -1))
            if paced:
                t0_log = rec.log_time_ns if t0_log is None else t0_log
                delay = t0 + (rec.log_time_ns - t0_log) / 1e9 - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            with cond:
                current[0] = rec.log_time_ns
            state = states.get((rig, stamp))
            if state is not None:  # the graph's step: its robot state, then its frame
                state_pubs[rig].put_raw(*state)
            pubs[rig].put_raw(rec.payload, rec.encoding)
            counts["frames"] += 1
            want = [(out_key(svc, rig, camera), stamp, seq) for svc in services if svc != "graph" or state is not None]
            if not paced:
                with cond:
                    ok = cond.wait_for(lambda want=want: all(w in answers for w in want), timeout=timeout_s)
                if not ok:
                    counts["unanswered"] += sum(w not in answers for w in want)
            if bar is not None:
                bar.update(1)
        if paced:
            time.sleep(min(timeout_s, 3.0))
            counts["unanswered"] = counts["frames"] * len(services) - counts["outputs"]
        if bar is not None:
            bar.close()
    counts["rigs"] = rigs
    return counts


def check(path: str, rtol: float, atol: float) -> tuple[dict, list[str]]:
    """Each ``@rerun/<key>`` message of ``path`` against the recorded one on ``<key>`` of the same frame."""
    from common.messages import REGISTRY, decode, schema_of_encoding
    from common.recording.header import read_header
    from common.recording.reader import read

    old: dict[tuple[str, int, int], tuple[bytes, str]] = {}
    new: dict[tuple[str, int, int], tuple[bytes, str]] = {}
    for r in read(path):
        h = read_header(r.payload)
        key = r.key.removeprefix(RERUN)
        (new if r.key.startswith(RERUN) else old)[(key, int(h.get("stamp_ns", 0)), int(h.get("seq", -1)))] = (r.payload, r.encoding)
    out = {"compared": 0, "equal": 0, "differ": 0, "missing_original": 0}
    lines: list[str] = []
    for k, (payload, enc) in sorted(new.items()):
        if k not in old:
            out["missing_original"] += 1
            continue
        cls = REGISTRY[schema_of_encoding(enc)[0]]
        diffs = differences(decode(old[k][0], cls, key=k[0]), decode(payload, cls, key=k[0]), rtol, atol)
        out["compared"] += 1
        if diffs:
            out["differ"] += 1
            if len(lines) < 40:
                lines += [f"{k[0]} frame seq {k[2]}: {d}" for d in diffs[:5]]
        else:
            out["equal"] += 1
    return out, lines


def main(argv: list[str] | None = None) -> int:
    from common.config import parse

    parser = argparse.ArgumentParser(prog="veg rerun", description=__doc__.split("\n\n")[0])
    parser.add_argument("file", help="the recording whose frames go through the services")
    parser.add_argument("--services", required=True, help="comma-separated: objects, hands, descriptors, graph (with objects and --demo)")
    parser.add_argument("--out", required=True, help="the MCAP file to write (IN's messages and the new outputs on @rerun/<key>)")
    parser.add_argument("--camera", default="front", help="the camera whose frames are re-run")
    parser.add_argument("--objects-model", default="", help="objects: the model (veg train objects)")
    parser.add_argument("--descriptors-model", default="", help="descriptors: the model (veg train descriptors)")
    parser.add_argument("--hands-model", default="", help="hands: a model other than the shipped one")
    parser.add_argument("--demo", default="", help="graph: the demonstration file the run's graph read (its <out>/imitation_demo.npz)")
    parser.add_argument("--paced", action="store_true", help="at the recording's pace (frames may be skipped) instead of one frame at a time")
    parser.add_argument("--timeout-s", type=float, default=30.0, help="seconds to wait for a frame's outputs")
    parser.add_argument("--check", action="store_true", help="compare the new outputs with the recorded ones; exit 1 if any differ")
    parser.add_argument("--rtol", type=float, default=1e-5, help="--check: relative tolerance on arrays and numbers")
    parser.add_argument("--atol", type=float, default=1e-6, help="--check: absolute tolerance")

    def build(a) -> tuple[list[str], dict[str, list[str]]]:
        from common.recording.info import MCAP_MAGIC

        services = [s for s in a.services.split(",") if s]
        bad = [s for s in services if s not in SERVICES]
        if bad or not services:
            raise ValueError(f"--services {a.services}: name some of {', '.join(SERVICES)}")
        if "graph" in services and (not a.demo or not Path(a.demo).is_file()):
            raise ValueError(f"--services graph: name the demonstration file the graph reads (--demo D.npz{': no such file' if a.demo else ''})")
        if "graph" in services and "objects" not in services:
            raise ValueError("--services graph: with learned perception it joins the objects service's detections: add objects")
        p = Path(a.file)
        if not p.is_file():
            raise ValueError(f"{p}: no such recording")
        with open(p, "rb") as f:
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise ValueError(f"{p}: not an MCAP recording")
        if not a.out.endswith(".mcap") or Path(a.out).exists():
            raise ValueError(f"--out {a.out}: a new .mcap file (it exists, or the name does not end in .mcap)")
        if not Path(a.out).resolve().parent.is_dir():
            raise ValueError(f"--out {a.out}: folder {Path(a.out).parent} does not exist")
        keys.stream("robot", "camera", a.camera, "rgbd")
        extra: dict[str, list[str]] = {}
        for svc, model in (("objects", a.objects_model), ("descriptors", a.descriptors_model), ("hands", a.hands_model)):
            if svc in services and svc != "hands" and not model:
                raise ValueError(f"--services {svc}: name its model (--{svc}-model M.pt)")
            if model:
                if not Path(model).is_file():
                    raise ValueError(f"--{svc}-model {model}: no such file")
                extra[svc] = ["--model", model]
        if "graph" in services:
            extra["graph"] = ["--demo", a.demo, "--perception", "learned"]
        if not frames_of(str(p), a.camera):
            raise ValueError(f"{p}: no frames of camera {a.camera!r} (veg/<rig>/camera/{a.camera}/rgbd)")
        if not a.timeout_s > 0:
            raise ValueError(f"--timeout-s {a.timeout_s}: must be positive")
        return services, extra

    args, (services, extra) = parse(parser, argv, build)
    got = rerun(args.file, args.out, services, args.camera, extra, args.paced, args.timeout_s, progress=sys.stderr.isatty())
    print(f"veg rerun: {got['frames']} frames ({', '.join(f'{r}: {n}' for r, n in got['rigs'].items())}) through {', '.join(services)}: "
          f"{got['outputs']} outputs, {got['unanswered']} unanswered; wrote {args.out}")
    if not args.check:
        return 0
    counts, lines = check(args.out, args.rtol, args.atol)
    for line in lines:
        print(f"  {line}")
    print(f"veg rerun --check: {json.dumps(counts)}")
    return 1 if counts["differ"] or counts["missing_original"] or got["unanswered"] else 0
