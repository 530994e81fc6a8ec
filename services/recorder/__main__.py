"""``veg record`` and ``veg replay``: thin wiring of services/recorder/node.py to the bus."""

from __future__ import annotations

import contextlib
import json
import sys
import time

from common.config import add_dataclass_arguments, dataclass_from_args
from common.messages import Empty
from common.procedures import REPLAY
from common.service import ServiceRuntime, parse, service_parser
from services.recorder.config import RecorderConfig, ReplayConfig
from services.recorder.node import Player, RecorderNode


def record_main(argv: list[str] | None = None) -> int:
    parser = service_parser("record", "Record veg/<rig>/** to an MCAP file until Ctrl-C.")
    add_dataclass_arguments(parser, RecorderConfig)
    parser.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (default: run until Ctrl-C)")

    def build(a) -> RecorderNode:
        if a.duration < 0:
            raise ValueError(f"--duration {a.duration}: must not be negative")
        config = dataclass_from_args(RecorderConfig, a)  # a missing folder fails here, named
        return RecorderNode(config, {"veg.command": {"argv": json.dumps(sys.argv)}})  # an unwritable file too (OSError)

    args, node = parse(parser, argv, build)
    config = node.config
    with contextlib.ExitStack() as cleanup:
        cleanup.callback(node.close)  # the file is finished even if the bus cannot open (closing twice is a no-op)
        rt = cleanup.enter_context(ServiceRuntime.from_args("recorder", args))
        node.on_error = lambda _e: rt.stop.set()
        rt.log.info("recording to %s", node.path)
        # --from-start: a first sample lost on the way (zenoh.ext neither recovers nor counts it) is
        # fetched from its publisher's cache before the next one is recorded (common.first_samples).
        subs = [rt.bus.subscribe(p, None, node.on_sample, mode="reliable", capacity=config.queue, from_start=config.from_start)
                for p in node.patterns()]

        def stats() -> dict:
            node.missed = sum(x.stats.missed for x in subs)
            s = node.stats()
            s["dropped"] += sum(x.stats.dropped for x in subs)
            s["fetched"] = sum(x.stats.fetched for x in subs)
            return s

        rt.ready()
        if args.duration:
            rt.stop.wait(args.duration)
        else:
            rt.wait(stats_every=5.0, stats=stats)
        for sub in subs:
            sub.drain(timeout=10.0)
            sub.close()
        final = node.close(stats())
        rt.log.info("wrote %s: %s", node.path, final)
        if final["dropped"]:
            rt.log.warning("%d messages were dropped: the writer could not keep up (raise --queue / --queue-mb or use --compression none)", final["dropped"])
        if final["missed"]:
            rt.log.warning("%d messages were seen missing on the bus and could not be recovered from their publishers' history", final["missed"])
        if final["gaps"]:
            rt.log.warning("%d sequence numbers are missing from the recording (per key: %s) (dropped here or lost on the way)",
                           final["gaps"], {k: v for k, v in node.gaps.by_key.items() if v})
        if node.error is not None:
            return 1
    return 0


def replay_main(argv: list[str] | None = None) -> int:
    parser = service_parser("replay", "Republish a recording on its original keys, or with --rig R on rig R (veg/robot/... -> veg/R/...).")
    parser.add_argument("file", help="MCAP file to replay")
    add_dataclass_arguments(parser, ReplayConfig, skip=("file", "rig"))
    args, player = parse(parser, argv, lambda a: Player(dataclass_from_args(ReplayConfig, a, rig=a.rig if a.rig_given else None)))
    config = player.config
    with ServiceRuntime.from_args("replay", args) as rt:
        def hold(_req: Empty) -> Empty:
            player.pause()
            rt.log.info("held (replay.pause)")
            return Empty()

        def go_on(_req: Empty) -> Empty:
            player.resume()
            rt.log.info("going on (replay.resume)")
            return Empty()

        rt.bus.serve_procedure(rt.rig, REPLAY.pause, hold)
        rt.bus.serve_procedure(rt.rig, REPLAY.resume, go_on)
        if config.pause:
            rt.log.info("held until `veg call replay.resume --rig %s`", rt.rig)
        rt.ready()
        pubs = {}
        for key in player.keys():
            # Reliable; blocking only when --fast (no pacing: back-pressure instead of drops); a short
            # history so that a subscriber joining late still gets the first messages.
            pubs[key] = rt.bus.publisher(key, None, reliable=True, block=config.fast, history=8)
        if pubs and config.wait_s:
            first = next(iter(pubs.values()))
            if not first.wait_matched(config.wait_s):
                rt.log.info("no subscriber yet on %s; replaying anyway", first.key)
        stats = player.run(lambda key, payload, enc: pubs[key].put_raw(payload, enc), rt.stop)
        time.sleep(0.3)  # let the last messages leave before the session closes
        rt.log.info("replayed %d messages (%d loop%s)", stats.messages, stats.loops, "" if stats.loops == 1 else "s")
    return 0


if __name__ == "__main__":
    sys.exit(record_main())
