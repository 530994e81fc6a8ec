"""``veg view``: the Foxglove views (common.views.convert) served live over the ``foxglove-sdk``
WebSocket server, on localhost by default: open Foxglove (or Lichtblick), "Open connection",
``ws://localhost:8765``.

The views come from the live bus (every rig's streams, or ``--topics``), or with ``--file``
from a recording (and its series) paced by its log times (``--rate``, ``--loop``). A message
that decodes but cannot be drawn is counted and skipped; the view goes on.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from dataclasses import dataclass, field

log = logging.getLogger("veg.view")


@dataclass
class ViewStats:
    received: int = 0
    views: int = 0
    undrawn: int = 0
    undecodable: int = 0
    channels: dict[tuple[str, str], object] = field(default_factory=dict)


class LiveViews:
    """Turns raw bus samples into Foxglove channel messages on a ``foxglove`` context's sinks (the
    WebSocket server): one channel per view topic and schema, made on first use."""

    def __init__(self, context=None):
        self.context = context
        self.stats = ViewStats()
        self._lock = threading.Lock()

    def _channel(self, topic: str, schema: str):
        import foxglove

        from common.views.convert import JSON_SCHEMAS, schema_record

        ch = self.stats.channels.get((topic, schema))
        if ch is None:
            name, enc, data = schema_record(schema)
            kw = {"context": self.context} if self.context is not None else {}
            ch = foxglove.Channel(topic, message_encoding="json" if schema in JSON_SCHEMAS else "protobuf",
                                  schema=foxglove.Schema(name=name, encoding=enc, data=data), **kw)
            self.stats.channels[(topic, schema)] = ch
        return ch

    def on_sample(self, key: str, payload: bytes, encoding: str, log_time_ns: int) -> None:
        from common.messages import REGISTRY, DecodeError, decode, schema_of_encoding
        from common.views.convert import has_views, views_of

        with self._lock:
            self.stats.received += 1
            parsed = schema_of_encoding(encoding)
            cls = REGISTRY.get(parsed[0]) if parsed else None
            if cls is None or parsed[1] != cls.VERSION:
                self.stats.undecodable += 1
                return
            if not has_views(cls.SCHEMA):
                return
            try:
                views = views_of(key, decode(payload, cls, key=key))
            except (DecodeError, ValueError, TypeError) as e:
                self.stats.undrawn += 1
                if self.stats.undrawn == 1 or self.stats.undrawn % 100 == 0:
                    log.warning("%s: no views of a message (%d so far): %s", key, self.stats.undrawn, e)
                return
            for v in views:
                self._channel(v.topic, v.schema).log(v.data, log_time=log_time_ns)
                self.stats.views += 1


def play_file(path: str, views: LiveViews, stop: threading.Event, rate: float = 1.0, loop: bool = False) -> int:
    """Feed ``views`` from a recording's series paced by log time; returns the messages read."""
    from common.recording.reader import read_series

    n = 0
    while not stop.is_set():
        t0_log, t0 = None, time.monotonic()
        for rec in read_series(path):
            if stop.is_set():
                break
            t0_log = rec.log_time_ns if t0_log is None else t0_log
            delay = t0 + (rec.log_time_ns - t0_log) / 1e9 / rate - time.monotonic()
            if delay > 0 and stop.wait(delay):
                break
            views.on_sample(rec.key, rec.payload, rec.encoding, time.time_ns())
            n += 1
        if not loop:
            break
    return n


def view_main(argv: list[str]) -> int:
    from common.cli import close_within, key_expr, stop_on_signals
    from common.config import parse
    from common.service import service_parser, setup_logging

    parser = service_parser("view", "Serve the Foxglove views (camera images, transforms, annotations, the graph in 3D, the cost) over a "
                            "WebSocket for Foxglove or Lichtblick (Open connection: ws://HOST:PORT), from the live bus or a recording.")
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (127.0.0.1: this machine only)")
    parser.add_argument("--port", type=int, default=8765, help="WebSocket port (0: any free port, printed)")
    parser.add_argument("--topics", type=key_expr, nargs="+", default=["veg/**"], help="bus keys to view (Zenoh key expressions)")
    parser.add_argument("--file", default="", help="view this recording instead of the live bus, paced by its log times")
    parser.add_argument("--rate", type=float, default=1.0, help="with --file: speed multiplier")
    parser.add_argument("--loop", action="store_true", help="with --file: start again at the end")
    parser.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: at Ctrl-C; with --file, at its end unless --loop)")

    def check(a):
        from pathlib import Path

        if not 0 <= a.port <= 65535:
            raise ValueError(f"--port {a.port}: not a port")
        if a.file and not Path(a.file).is_file():
            raise ValueError(f"--file {a.file}: no such recording")
        if not a.rate > 0:
            raise ValueError(f"--rate {a.rate}: must be positive")
        return a

    args, _ = parse(parser, argv, check)  # a bad flag: exit 2 before the server or the bus starts
    setup_logging(args.log_level or "INFO")
    import foxglove

    foxglove.set_log_level("WARNING")
    try:
        server = foxglove.start_server(name="veg", host=args.host, port=args.port)
    except Exception as e:  # noqa: BLE001 - the SDK raises its own error type for a busy port
        print(f"veg view: error: cannot serve on {args.host}:{args.port}: {e}", file=sys.stderr)
        return 2
    print(f"veg view: serving Foxglove views on ws://{args.host}:{server.port} ({'file ' + args.file if args.file else 'live bus ' + ' '.join(args.topics)}); "
          "in Foxglove: Open connection, Foxglove WebSocket", flush=True)
    stop = threading.Event()
    stop_on_signals(stop)
    views = LiveViews()
    started = time.monotonic()
    if args.duration:
        threading.Timer(args.duration, stop.set).start()
    try:
        if args.file:
            n = play_file(args.file, views, stop, args.rate, args.loop)
            log.info("played %d messages of %s", n, args.file)
            if not args.duration:
                stop.set()
            stop.wait()
        else:
            from common.bus import Bus

            bus = Bus(args.bus_config).open()
            try:
                for t in args.topics:
                    bus.subscribe(t, None, lambda s: views.on_sample(s.key, s.payload, s.encoding, s.recv_ns), mode="reliable")
                while not stop.wait(10.0):
                    st = views.stats
                    log.info("%d messages in, %d views out on %d channels (%d undrawn) in %.0f s", st.received, st.views, len(st.channels),
                             st.undrawn, time.monotonic() - started)
            finally:
                close_within(bus)
    finally:
        server.stop()
    st = views.stats
    print(f"veg view: {st.received} messages in, {st.views} views out on {len(st.channels)} channels" + (f", {st.undrawn} undrawn" if st.undrawn else ""))
    return 0

