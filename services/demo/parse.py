"""``veg demo parse``: a recorded demonstration -> its demonstration graph file (``demo_graph.py``).

    veg demo parse demo.mcap --out demo_graph.npz                      # learned perception (default)
    veg demo parse demo.mcap --out demo_graph.npz --perception groundtruth   # named oracle

The recording is one made by ``veg demo record`` (camera frames with their calibration, the
episode events, and, unless recorded with ``--no-ground-truth``, the simulator's ground truth).
Its first episode is parsed.

* ``--perception learned``: the objects, hands and descriptors services run as separate
  processes on the bus (``--rig``, default ``demo``); this process replays the recording's
  step-aligned frames of ``--camera`` on ``veg/<rig>/camera/<camera>/rgbd`` one at a time and
  waits for all three services' results with that frame's stamp before the next (the services
  keep only the latest frame, so a paced replay would lose frames to a slow detector). A frame
  whose results do not all come within ``--timeout`` is logged, named, and left out (its nodes
  NaN), never filled with zeros.
* ``--perception groundtruth`` (a **named oracle**, for evaluation and ablations): object
  centroids and hand keypoints from the recording's ground-truth stream
  (``veg/<rig>/sim/groundtruth/scene``), the grasp state from its thumb-index aperture through
  the hands service's own hysteresis (``common.gripper``); no process is started.

Bad arguments (no such file, no ground truth in it, a model file missing, an output name not
ending in ``.npz``) exit with status 2 before any work.
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common import keys
from common.config import add_dataclass_arguments, dataclass_from_args, parse
from common.graph.config import GraphConfig
from common.graph.demo_graph import DemoGraph, build
from common.graph.nodes import DEMO_HAND
from common.gripper import CLOSE_BELOW, CLOSED, DWELL, OPEN_ABOVE, demo_states, grasp_events
from common.messages import (DecodeError, DescriptorImage, Episode, GroundTruth, HandKeypoints, ObjectDetections,
                             RGBDFrame, decode)
from common.recording.reader import channels, read

log = logging.getLogger("veg.demo.parse")
STEP_TOL_S = 1e-3  # a frame within this of reset + k * step_s is step-aligned


@dataclass(frozen=True)
class Recording:
    """What of a demonstration recording parsing needs: the first episode's settings and keys."""

    path: Path
    rig: str
    task: str
    seed: int
    step_s: float
    reset_ns: int
    end_ns: int | None
    ground_truth_key: str | None
    camera_keys: dict[str, str]  # camera -> key


def open_recording(path: str | Path) -> Recording:
    """Check a recording and find its first episode; ValueError naming what is missing."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such recording")
    try:
        chans = dict(channels(path))
    except Exception as e:  # noqa: BLE001 - any reader error is "not a recording"
        raise ValueError(f"{path}: not a readable MCAP recording: {e}") from None
    ep_keys = [k for k in chans if k.endswith("/sim/episode")]
    if not ep_keys:
        raise ValueError(f"{path}: no episode events (veg/<rig>/sim/episode): not a recording of `veg demo record`")
    ep_key = ep_keys[0]
    rig = ep_key.split("/")[1]
    reset = end = None
    for rec in read(path, topics=[ep_key]):
        ep = decode(rec.payload, Episode, key=rec.key)
        if ep.event == "reset" and reset is None:
            reset = ep
        elif ep.event == "end" and reset is not None:
            end = ep
            break
    if reset is None:
        raise ValueError(f"{path}: no reset event on {ep_key}")
    gt_key = keys.sim_ground_truth(rig)
    cams = {k.split("/")[3]: k for k in chans if k.startswith(f"veg/{rig}/camera/") and k.endswith("/rgbd")}
    return Recording(path, rig, reset.task, reset.seed, reset.step_s, reset.header.stamp_ns,
                     None if end is None else end.header.stamp_ns, gt_key if gt_key in chans else None, cams)


def _in_episode(rec: Recording, stamp_ns: int) -> bool:
    return stamp_ns >= rec.reset_ns and (rec.end_ns is None or stamp_ns <= rec.end_ns)


def _step_aligned(rec: Recording, stamp_ns: int) -> bool:
    t = (stamp_ns - rec.reset_ns) / 1e9
    return abs(t - round(t / rec.step_s) * rec.step_s) < STEP_TOL_S


def _meta(rec: Recording, perception: str, camera: str | None, **more: Any) -> dict[str, Any]:
    return {"perception": perception, "source": str(rec.path), "task": rec.task, "seed": rec.seed, "rig": rec.rig,
            "camera": camera, "step_s": rec.step_s, **more}


def _gripper(apertures: np.ndarray, close_below: float, open_above: float):
    states, events = grasp_events(apertures, close_below, open_above)
    return np.array([s == CLOSED for s in states]), events


# --------------------------------------------------------------------------- ground truth (named oracle)


def parse_groundtruth(rec: Recording, config: GraphConfig = GraphConfig()) -> DemoGraph:
    """The demonstration graph from the recording's simulator ground truth (a NAMED ORACLE)."""
    if rec.ground_truth_key is None:
        raise ValueError(f"{rec.path}: no ground truth ({keys.sim_ground_truth(rec.rig)}): recorded with --no-ground-truth? "
                         "use --perception learned")
    msgs = [decode(r.payload, GroundTruth, key=r.key) for r in read(rec.path, topics=[rec.ground_truth_key])]
    msgs = [m for m in msgs if _in_episode(rec, m.header.stamp_ns)]
    if len(msgs) < 2:
        raise ValueError(f"{rec.path}: {len(msgs)} ground-truth message(s) in the first episode, need at least 2")
    names = tuple(msgs[0].object_names)
    objects = np.full((len(msgs), len(names), 3), np.nan)
    hand = np.full((len(msgs), len(DEMO_HAND), 3), np.nan)
    for t, m in enumerate(msgs):
        pos = {n: p[:3] for n, p in zip(m.object_names, m.object_poses)}
        objects[t] = [pos.get(n, (np.nan,) * 3) for n in names]
        kp = dict(zip(m.keypoint_names, m.keypoints))
        hand[t] = [kp.get(n, (np.nan,) * 3) for n in DEMO_HAND]
    stamps = np.array([(m.header.stamp_ns - rec.reset_ns) / 1e9 for m in msgs])
    ap = np.array([m.aperture for m in msgs])
    gripper, events = _gripper(ap, CLOSE_BELOW, OPEN_ABOVE)
    meta = _meta(rec, "groundtruth", None, oracle="simulator ground truth: a named oracle, for evaluation and ablations",
                 grasp_thresholds=[CLOSE_BELOW, OPEN_ABOVE])
    return build(names, stamps, objects, np.zeros(objects.shape[:2], bool), hand, ap, gripper, events, meta, config)


# --------------------------------------------------------------------------- learned perception over the bus


SERVICES = ("objects", "hands", "descriptors")


class _Collector:
    """Results of the three services, by source stamp."""

    def __init__(self) -> None:
        self.got: dict[int, dict[str, Any]] = {}
        self.cond = threading.Condition()

    def on(self, service: str):
        def handler(msg) -> None:
            with self.cond:
                self.got.setdefault(msg.header.stamp_ns, {})[service] = msg
                self.cond.notify_all()
        return handler

    def wait(self, stamp_ns: int, timeout: float) -> dict[str, Any]:
        end = time.monotonic() + timeout
        with self.cond:
            while len(self.got.get(stamp_ns, {})) < len(SERVICES) and time.monotonic() < end:
                self.cond.wait(max(end - time.monotonic(), 0.0))
            return dict(self.got.get(stamp_ns, {}))


def step_frames(rec: Recording, camera: str) -> list[RGBDFrame]:
    """The first episode's step-aligned frames of ``camera`` (undecodable ones logged and skipped)."""
    out, bad = [], 0
    for r in read(rec.path, topics=[rec.camera_keys[camera]]):
        try:
            f = decode(r.payload, RGBDFrame, key=r.key)
        except DecodeError as e:
            bad += 1
            log.warning("%s", e)
            continue
        if _in_episode(rec, f.header.stamp_ns) and _step_aligned(rec, f.header.stamp_ns):
            out.append(f)
    if bad:
        log.warning("%s: %d undecodable frame(s) skipped", rec.path, bad)
    return out


def parse_learned(rec: Recording, camera: str, models: dict[str, str], bus_config, rig: str = "demo",
                  timeout: float = 30.0, start_timeout: float = 120.0, config: GraphConfig = GraphConfig(),
                  out=sys.stderr) -> DemoGraph:
    """Replay the step frames through the objects, hands and descriptors services (separate
    processes on the bus), frame by frame; the demonstration graph of their results."""
    from common.bus import Bus
    from common.launcher import build_children, launched

    frames = step_frames(rec, camera)
    if len(frames) < 2:
        raise ValueError(f"{rec.path}: {len(frames)} step-aligned frame(s) of camera {camera!r} in the first episode")
    flags = {f"{s}@{rig}": ["--camera", camera] + (["--model", models[s]] if models.get(s) else []) for s in SERVICES}
    children = build_children([f"{s}@{rig}" for s in SERVICES], flags, bus_config)
    col = _Collector()
    results: list[dict[str, Any]] = []
    t0 = time.monotonic()
    with launched(children, join_s=30, max_restarts=0, out=out) as launcher, Bus(bus_config) as bus:
        subs = {"objects": (keys.objects_detections(rig, camera), ObjectDetections),
                "hands": (keys.hands_keypoints(rig, camera), HandKeypoints),
                "descriptors": (keys.descriptors_image(rig, camera), DescriptorImage)}
        for s, (key, cls) in subs.items():
            bus.subscribe(key, cls, col.on(s), mode="reliable", history=False)
        pub = bus.publisher(keys.camera_rgbd(rig, camera), RGBDFrame, reliable=True, block=True)
        bus.wait_alive([(rig, s) for s in SERVICES], start_timeout, failed=launcher.failure, what="perception for veg demo parse")
        if not pub.wait_matched(start_timeout):
            raise RuntimeError(f"no perception service subscribed to {pub.key} within {start_timeout:.0f} s")
        answered: set[str] = set()
        for i, f in enumerate(frames):
            if launcher.failure():
                raise RuntimeError(f"a perception service gave up: {launcher.failure()}")
            pub.publish(f, keep_header=True)
            got = col.wait(f.header.stamp_ns, timeout)
            if len(got) < len(SERVICES):  # once more: a service may have been busy starting up
                pub.publish(f, keep_header=True)
                got = col.wait(f.header.stamp_ns, timeout)
            missing = [s for s in SERVICES if s not in got]
            if missing:
                log.warning("frame %d (stamp %d): no %s result within %.0f s: its nodes left out", i, f.header.stamp_ns,
                            "/".join(missing), timeout)
            results.append(got)
            answered |= set(got)
            if i == 2 and answered != set(SERVICES):  # not one result in three frames: wiring, not a slow detector
                raise RuntimeError(f"no result from {', '.join(sorted(set(SERVICES) - answered))} for the first 3 frames")
    log.info("%d frames through perception in %.1f s", len(frames), time.monotonic() - t0)
    return assemble(rec, camera, models, frames, results, config)


def assemble(rec: Recording, camera: str, models: dict[str, str], frames: list[RGBDFrame], results: list[dict[str, Any]],
             config: GraphConfig = GraphConfig()) -> DemoGraph:
    """The demonstration graph of the services' results, one dict (service -> message) per frame."""
    names = tuple(sorted({o.name for r in results if "objects" in r for o in r["objects"].objects}))
    T, n = len(frames), len(names)
    if not n:
        raise ValueError(f"{rec.path}: the objects service found no object in {T} frames")
    objects, stale = np.full((T, n, 3), np.nan), np.zeros((T, n), bool)
    hand, ap = np.full((T, len(DEMO_HAND), 3), np.nan), np.full(T, np.nan)
    h, w = frames[0].color.height, frames[0].color.width
    masks = np.zeros((T, n, h, w), bool)
    desc = None
    for t, r in enumerate(results):
        if "objects" in r:
            for o in r["objects"].objects:
                j = names.index(o.name)
                objects[t, j], stale[t, j] = o.centroid, o.stale
                if o.mask is not None and o.mask.shape == (h, w):
                    masks[t, j] = o.mask > 0
        if "hands" in r and r["hands"].detected:
            k = r["hands"]
            kp = dict(zip(k.keypoint_names, k.xyz))
            hand[t] = [kp.get(x, (np.nan,) * 3) for x in DEMO_HAND]
            ap[t] = k.aperture
        if "descriptors" in r:
            d = r["descriptors"].data
            if desc is None:
                desc = np.zeros((T, *d.shape), np.float16)
            if d.shape == desc.shape[1:]:
                desc[t] = d
    # the grasp state per frame from the hands service's apertures (NaN: not measured), offline as
    # hands.node.parse_demonstration does: events dated at their onset, not grasp_dwell - 1 frames
    # later as the live service publishes them (a gripper that late closes after the hand lifts)
    states, events = demo_states(ap, CLOSE_BELOW, OPEN_ABOVE, DWELL)
    gripper = np.array([s == "closed" for s in states])
    views = {"depth": np.stack([f.depth_m() for f in frames]), "masks": masks,
             "K": np.stack([f.calibration.K for f in frames]), "pose": np.stack([f.calibration.pose for f in frames])}
    if desc is not None:
        views["descriptors"] = desc
    stamps = np.array([(f.header.stamp_ns - rec.reset_ns) / 1e9 for f in frames])
    meta = _meta(rec, "learned", camera, models={s: models.get(s) or "(service default)" for s in SERVICES},
                 missing_frames=[t for t, r in enumerate(results) if len(r) < len(SERVICES)],
                 grasp_thresholds=[CLOSE_BELOW, OPEN_ABOVE])
    return build(names, stamps, objects, stale, hand, ap, gripper, events, meta, config, views)


# --------------------------------------------------------------------------- CLI


def ensure_hands_model(path: Path) -> None:
    """Train the hands model at ``path`` (``veg train hands``'s defaults, its own process) when no file is there."""
    if path.is_file():
        return
    print(f"veg demo parse: no hands model at {path}; training one (veg train hands --out {path})", file=sys.stderr)
    subprocess.run([sys.executable, "-m", "common.cli", "train", "hands", "--out", str(path)], check=True)


def build_parser() -> argparse.ArgumentParser:
    from common.bus_config import BusConfig

    p = argparse.ArgumentParser(prog="veg demo parse", description="Parse a recorded demonstration into its demonstration graph "
                                "(nodes, smoothed tracks, anchors and the gripper sequence per step).")
    p.add_argument("file", help="the demonstration's MCAP recording (veg demo record)")
    p.add_argument("--out", required=True, help="demonstration graph file to write (.npz)")
    p.add_argument("--perception", choices=("learned", "groundtruth"), default="learned",
                   help="learned: the objects/hands/descriptors services over the bus; groundtruth: the recording's "
                        "simulator ground truth (a named oracle)")
    p.add_argument("--camera", default="front", help="learned: the camera whose frames are parsed")
    p.add_argument("--objects-model", default="", help="learned: model file of the objects service (veg train objects)")
    p.add_argument("--hands-model", default="models/hands.pt", help="learned: model file of the hands service (veg train hands)")
    p.add_argument("--descriptors-model", default="", help="learned: model file of the descriptors service (veg train descriptors)")
    p.add_argument("--rig", default="demo", help="learned: rig the perception services run on")
    p.add_argument("--timeout", type=float, default=30.0, help="learned: seconds to wait for a frame's results")
    p.add_argument("--start-timeout", type=float, default=120.0, help="learned: seconds to wait for the services to come up")
    add_dataclass_arguments(p, GraphConfig)
    BusConfig.add_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    from common.bus import BusError
    from common.liveliness import ServicesAbsent
    from common.service import setup_logging

    parser = build_parser()

    def check(a) -> tuple[Recording, GraphConfig, dict[str, str]]:  # everything refused before any work
        out = Path(a.out)
        if out.suffix != ".npz":
            raise ValueError(f"--out {out}: the demonstration graph file's name must end in .npz")
        if not a.timeout > 0 or not a.start_timeout > 0:
            raise ValueError("--timeout and --start-timeout must be positive seconds")
        cfg = dataclass_from_args(GraphConfig, a)
        rec = open_recording(a.file)
        models = {"objects": a.objects_model, "hands": a.hands_model, "descriptors": a.descriptors_model}
        if a.perception == "groundtruth":
            if rec.ground_truth_key is None:
                raise ValueError(f"{a.file}: no ground truth in this recording (recorded with --no-ground-truth?)")
        else:
            keys.check_rig(a.rig)
            if a.camera not in rec.camera_keys:
                raise ValueError(f"--camera {a.camera!r}: the recording has camera(s) {', '.join(rec.camera_keys) or 'none'}")
            for s in ("objects", "descriptors"):
                if not models[s]:
                    raise ValueError(f"--{s}-model: learned perception needs the {s} service's model file (veg train {s})")
            for s, m in models.items():  # the hands model at its default path is trained when missing (below)
                if m and not Path(m).is_file() and not (s == "hands" and m == parser.get_default("hands_model")):
                    raise ValueError(f"--{s}-model {m}: no such model file (veg train {s} makes it)")
        out.parent.mkdir(parents=True, exist_ok=True)
        return rec, cfg, models

    args, (rec, cfg, models) = parse(parser, argv, check)
    setup_logging(None)
    t0 = time.monotonic()
    try:
        if args.perception == "groundtruth":
            g = parse_groundtruth(rec, cfg)
        else:
            ensure_hands_model(Path(models["hands"]))
            g = parse_learned(rec, args.camera, models, args.bus_config, args.rig, args.timeout, args.start_timeout, cfg)
    except (ValueError, RuntimeError, BusError, ServicesAbsent) as e:  # e.g. no object moves: attention has no anchor; a service that never answers
        print(f"veg demo parse: {e}", file=sys.stderr)
        return 1
    g.save(args.out)
    first = {}
    for row in g.anchor_names():
        for a in row:
            first.setdefault(a, len(first))
    print(f"{args.out}: {len(g.stamps)} frames of {rec.task} (seed {rec.seed}), perception={g.meta['perception']}, "
          f"objects {', '.join(g.names)}; anchors {', '.join(first)}; gripper {', '.join(f'{e} at {t}' for t, e in g.events) or 'no event'}; "
          f"{time.monotonic() - t0:.1f} s")
    print(json.dumps({"out": args.out, "frames": len(g.stamps), "perception": g.meta["perception"], "anchors": list(first),
                      "events": [list(e) for e in g.events]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
