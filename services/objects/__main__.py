"""``veg objects``: detect the trained objects in camera frames, publish detections with the frame's header."""

from __future__ import annotations

import os
import sys
import threading

from common import keys
from common.bus import RawSample
from common.config import add_dataclass_arguments, dataclass_from_args
from common.messages import DecodeError, ObjectDetections, RGBDFrame, decode, encode
from common.record import read_seq
from common.service import ServiceRuntime, parse_service_args, service_parser
from common.training import ModelFileError, choose_device, set_threads
from services.objects.config import DetectConfig, ObjectsConfig
from services.objects.draw import save_overlay
from services.objects.node import ObjectsNode


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("objects", "Detect objects in veg/<rig>/camera/<camera>/rgbd, publish veg/<rig>/objects/<camera>/detections.")
    add_dataclass_arguments(parser, ObjectsConfig)
    args = parse_service_args(parser, argv)
    try:
        config = dataclass_from_args(ObjectsConfig, args)
        replica = config.replica if config.replica >= 0 else int(os.environ.get("VEG_REPLICA", "0"))
        replicas = config.replicas if args.replicas is not None else int(os.environ.get("VEG_REPLICAS", config.replicas))
        set_threads(config.threads)
        node = ObjectsNode.from_file(config.model, choose_device(config.device), camera=config.camera, replica=replica,
                                     replicas=replicas, cfg=DetectConfig(min_score=config.min_score))
    except (ValueError, ModelFileError) as e:
        parser.error(str(e))
    with ServiceRuntime.from_args("objects", args) as rt:
        pub = rt.bus.publisher(keys.objects_detections(args.rig, config.camera), ObjectDetections)
        latest: list[RawSample | None] = [None]
        ready = threading.Condition()
        state = {"malformed": 0}

        def on_raw(s: RawSample) -> None:  # a cheap header read: frames of other replicas go at once
            seq = read_seq(s.payload)
            if seq is None:  # not a veg message: counted and dropped
                state["malformed"] += 1
                return
            if not node.mine(seq):
                node.stats.skipped += 1
                return
            with ready:
                latest[0] = s  # latest only: a frame waiting here is replaced by a newer one
                ready.notify()

        def work() -> None:
            while not rt.stop.is_set():
                with ready:
                    ready.wait_for(lambda: latest[0] is not None or rt.stop.is_set(), timeout=0.5)
                    s, latest[0] = latest[0], None
                if s is None:
                    continue
                try:
                    frame = decode(s.payload, RGBDFrame, key=s.key)
                except DecodeError as e:
                    state["malformed"] += 1
                    rt.log.warning("dropped a malformed frame: %s", e)
                    continue
                try:
                    out = node.process(frame)
                except Exception:  # noqa: BLE001 - one bad frame must not stop the service
                    state["errors"] = state.get("errors", 0) + 1
                    rt.log.exception("frame seq %d failed", frame.header.seq)
                    continue
                if config.snapshot and not state.get("snapshot"):
                    state["snapshot"] = str(save_overlay(config.snapshot, frame, out))
                    rt.log.info("wrote %s (%d objects)", config.snapshot, len(out.objects))
                pub.put_raw(encode(out), ObjectDetections.encoding())  # keeps the source frame's header (seq too)

        rt.bus.subscribe(keys.camera_rgbd(args.rig, config.camera), None, on_raw, mode="reliable", capacity=64)
        worker = threading.Thread(target=work, name="objects", daemon=True)
        worker.start()
        rt.log.info("objects %s from %s; replica %d of %d", ", ".join(node.names), config.model, replica, replicas)
        rt.wait(stats_every=10.0, stats=lambda: {**node.stats.as_dict(), **state})
        worker.join(timeout=2.0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
