"""``veg demo parse``: a recorded demonstration -> its demonstration file (``common/graph/demo.py``).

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
import sys
import threading
import time
from pathlib import Path
from typing import Any

from common import keys
from common.config import add_dataclass_arguments, dataclass_from_args, parse
from common.graph.config import GraphConfig
from common.graph.demo import ImitationDemo
from common.graph.demo_graph import DemoGraph
from common.tasks import get_task
from common.messages import DescriptorImage, HandKeypoints, ObjectDetections, RGBDFrame
from services.demo.config import ParseConfig
from services.demo.node import Recording, services_for, assemble, open_recording, parse_groundtruth, step_frames

log = logging.getLogger("veg.demo.parse")


# --------------------------------------------------------------------------- learned perception over the bus


class _Collector:
    """Results of the three services, by source stamp."""

    def __init__(self, services: tuple[str, ...]) -> None:
        self.services = services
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
            while len(self.got.get(stamp_ns, {})) < len(self.services) and time.monotonic() < end:
                self.cond.wait(max(end - time.monotonic(), 0.0))
            return dict(self.got.get(stamp_ns, {}))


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
    services = services_for(models)
    flags = {f"{s}@{rig}": ["--camera", camera] + (["--model", models[s]] if models.get(s) else []) for s in services}
    children = build_children([f"{s}@{rig}" for s in services], flags, bus_config)
    col = _Collector(services)
    results: list[dict[str, Any]] = []
    t0 = time.monotonic()
    with launched(children, join_s=30, max_restarts=0, out=out) as launcher, Bus(bus_config) as bus:
        subs = {"objects": (keys.objects_detections(rig, camera), ObjectDetections),
                "hands": (keys.hands_keypoints(rig, camera), HandKeypoints),
                "descriptors": (keys.descriptors_image(rig, camera), DescriptorImage)}
        for s, (key, cls) in subs.items():
            if s not in services:
                continue
            bus.subscribe(key, cls, col.on(s), mode="reliable", history=False)
        pub = bus.publisher(keys.camera_rgbd(rig, camera), RGBDFrame, reliable=True, block=True)
        bus.wait_alive([(rig, s) for s in services], start_timeout, failed=launcher.failure, what="perception for veg demo parse")
        if not pub.wait_matched(start_timeout):
            raise RuntimeError(f"no perception service subscribed to {pub.key} within {start_timeout:.0f} s")
        answered: set[str] = set()
        for i, f in enumerate(frames):
            if launcher.failure():
                raise RuntimeError(f"a perception service gave up: {launcher.failure()}")
            pub.publish(f, keep_header=True)
            got = col.wait(f.header.stamp_ns, timeout)
            if len(got) < len(services):  # once more: a service may have been busy starting up
                pub.publish(f, keep_header=True)
                got = col.wait(f.header.stamp_ns, timeout)
            missing = [s for s in services if s not in got]
            if missing:
                log.warning("frame %d (stamp %d): no %s result within %.0f s: its nodes left out", i, f.header.stamp_ns,
                            "/".join(missing), timeout)
            results.append(got)
            answered |= set(got)
            if i == 2 and answered != set(services):  # not one result in three frames: wiring, not a slow detector
                raise RuntimeError(f"no result from {', '.join(sorted(set(services) - answered))} for the first 3 frames")
    log.info("%d frames through perception in %.1f s", len(frames), time.monotonic() - t0)
    return assemble(rec, camera, models, frames, results, config)


# --------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    from common.bus_config import BusConfig

    p = argparse.ArgumentParser(prog="veg demo parse", description="Parse a recorded demonstration into its demonstration file "
                                "(nodes, smoothed tracks, anchors and the gripper sequence per frame, and the plan per episode step).")
    p.add_argument("file", help="the demonstration's MCAP recording (veg demo record)")
    add_dataclass_arguments(p, ParseConfig)
    add_dataclass_arguments(p, GraphConfig)
    BusConfig.add_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    from common.bus import BusError
    from common.liveliness import ServicesAbsent
    from common.service import setup_logging

    parser = build_parser()

    def check(a) -> tuple[Recording, GraphConfig, ParseConfig]:  # everything refused before any work
        pc = dataclass_from_args(ParseConfig, a)
        cfg = dataclass_from_args(GraphConfig, a)
        rec = open_recording(a.file)
        if pc.perception == "groundtruth" and rec.ground_truth_key is None:
            raise ValueError(f"{a.file}: no ground truth in this recording (recorded with --no-ground-truth?)")
        if pc.perception == "learned" and not pc.descriptors_model and get_task(rec.task).edge_weights.point > 0:
            raise ValueError(f"{a.file}: task {rec.task} weighs point edges, whose nodes need the descriptors service: "
                             "--descriptors-model M.pt (veg train descriptors)")
        if pc.perception == "learned" and pc.camera not in rec.camera_keys:
            raise ValueError(f"--camera {pc.camera!r}: the recording has camera(s) {', '.join(rec.camera_keys) or 'none'}")
        Path(pc.out).parent.mkdir(parents=True, exist_ok=True)
        return rec, cfg, pc

    args, (rec, cfg, pc) = parse(parser, argv, check)
    models = pc.models()
    setup_logging(None)
    t0 = time.monotonic()
    try:
        if pc.perception == "groundtruth":
            g = parse_groundtruth(rec, cfg)
        else:
            g = parse_learned(rec, pc.camera, models, args.bus_config, pc.rig, pc.timeout, pc.start_timeout, cfg)
        demo = ImitationDemo.from_frames(g)  # the one demonstration file: the frames and the episode's plan
    except (ValueError, RuntimeError, BusError, ServicesAbsent) as e:  # e.g. no object moves: attention has no anchor; a service that never answers
        print(f"veg demo parse: {e}", file=sys.stderr)
        return 1
    demo.save(pc.out)
    first = {}
    for row in g.anchor_names():
        for a in row:
            first.setdefault(a, len(first))
    print(f"{pc.out}: {len(g.stamps)} frames of {rec.task} (seed {rec.seed}), perception={g.meta['perception']}, "
          f"objects {', '.join(g.names)}; anchors {', '.join(first)}; gripper {', '.join(f'{e} at {t}' for t, e in g.events) or 'no event'}; "
          f"{time.monotonic() - t0:.1f} s")
    print(json.dumps({"out": pc.out, "frames": len(g.stamps), "perception": g.meta["perception"], "anchors": list(first),
                      "events": [list(e) for e in g.events]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
