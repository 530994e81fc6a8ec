"""``veg keys`` (what is on the bus: keys, schemas, rates) and ``veg call`` (a service's procedure by
hand, e.g. ``veg call sim.reset '{"task": "push-straight"}'``), beside ``veg echo``/``hz``/``list``."""

from __future__ import annotations

import dataclasses
import json
import sys
import threading
import time
from typing import Any

import numpy as np

from common.bus import Bus, RawSample
from common.cli import close_within, key_expr, short_repr, stop_on_signals
from common.config import parse
from common.errors import RemoteError, RpcTimeout
from common.messages import Message, schema_of_encoding
from common.procedures import REPLAY, SIM, Procedure
from common.service import service_parser, setup_logging

TABLES = {t.service: t for t in (SIM, REPLAY)}  # every service's procedures (common.procedures)


def keys_main(argv: list[str]) -> int:
    parser = service_parser("keys", "List the keys that carry messages on the bus, with schema, rate and bandwidth "
                                    "(listens for --duration s; procedures are listed by veg call --list).")
    parser.add_argument("key", nargs="?", default="veg/**", type=key_expr, help="key expression to listen on (default: veg/**)")
    parser.add_argument("--duration", type=float, default=2.0, help="seconds to listen")
    parser.add_argument("--json", action="store_true", help="one JSON object per key instead of a table")
    args, _ = parse(parser, argv, lambda a: _positive(a.duration, "duration"))
    setup_logging(args.log_level or "WARNING")
    seen: dict[str, dict[str, Any]] = {}
    lock = threading.Lock()

    def on(sample: RawSample) -> None:
        with lock:
            s = seen.setdefault(sample.key, {"count": 0, "bytes": 0, "encoding": sample.encoding})
            s["count"] += 1
            s["bytes"] += len(sample.payload)

    stop = threading.Event()
    stop_on_signals(stop)
    bus = Bus(args.bus_config).open()
    try:
        sys.stderr.write(f"listening on {args.key} for {args.duration:g} s ...\n")  # before anything prints, in one write
        sys.stderr.flush()
        bus.subscribe(args.key, None, on, mode="reliable")
        t0 = time.monotonic()
        stop.wait(args.duration)
        span = max(time.monotonic() - t0, 1e-9)
    finally:
        close_within(bus)
    rows = []
    for key in sorted(seen):
        s = seen[key]
        parsed = schema_of_encoding(s["encoding"])
        rows.append({"key": key, "schema": f"{parsed[0]}/{parsed[1]}" if parsed else (s["encoding"] or "-"),
                     "count": s["count"], "rate_hz": round(s["count"] / span, 2), "mb_s": round(s["bytes"] / span / 1e6, 3)})
    if args.json:
        for r in rows:
            print(json.dumps(r))
    elif not rows:
        print(f"no messages on {args.key} in {args.duration:g} s")
    else:
        kw, sw = max(len(r["key"]) for r in rows), max(len(r["schema"]) for r in rows)
        print(f"{'key':<{kw}}  {'schema':<{sw}}  {'rate':>9}  {'MB/s':>7}")
        for r in rows:
            print(f"{r['key']:<{kw}}  {r['schema']:<{sw}}  {r['rate_hz']:>7.1f}Hz  {r['mb_s']:>7.3f}")
    return 0


def _positive(v: float, name: str) -> None:
    if not v > 0:
        raise ValueError(f"--{name} {v}: must be positive")


def find_procedure(name: str) -> Procedure:
    """``service.procedure`` (``sim.reset``) -> its :class:`Procedure`; ValueError listing them all."""
    service, _, proc = name.partition(".")
    table = TABLES.get(service)
    if table is not None:
        try:
            return table[proc]
        except KeyError:
            pass
    known = ", ".join(f"{t}.{p.name}" for t, tab in TABLES.items() for p in tab)
    raise ValueError(f"no procedure {name!r}; known: {known}")


def request_from_json(proc: Procedure, text: str) -> Message:
    """The procedure's request built from a JSON object of its fields (arrays as lists);
    ValueError naming a bad field."""
    return message_from_json(proc.request, text)


def message_from_json(cls: type[Message], text: str) -> Message:
    """A ``cls`` message built from a JSON object of its fields (arrays as lists); ValueError
    naming a bad field."""
    try:
        given = json.loads(text) if text else {}
    except json.JSONDecodeError as e:
        raise ValueError(f"request {text!r} is not JSON: {e}") from None
    if not isinstance(given, dict):
        raise ValueError(f"request must be a JSON object of {cls.__name__}'s fields, got {type(given).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "header"}
    unknown = sorted(set(given) - set(fields))
    if unknown:
        raise ValueError(f"{cls.__name__} has no field {', '.join(unknown)}; its fields: {', '.join(fields) or '(none)'}")
    kw: dict[str, Any] = {}
    for k, v in given.items():
        spec = fields[k].metadata.get("array")
        if spec is not None:
            a = np.asarray(v, dtype=(spec.dtypes or ("float64",))[0])
            problem = spec.check(a)
            if problem:
                raise ValueError(f"{cls.__name__}.{k}: {problem}")
            v = a
        kw[k] = v
    msg = cls(**kw)
    msg.validate()
    return msg


def pub_main(argv: list[str]) -> int:
    from common.messages import REGISTRY, Header

    parser = service_parser("pub", "Publish a message built from JSON, e.g. veg pub veg/robot/sim/robot/action veg.Action "
                                   "'{\"u\": [0.01, 0, 0, 0]}'.")
    parser.add_argument("key", type=key_expr, help="the key to publish on")
    parser.add_argument("schema", help=f"the message's schema name ({', '.join(sorted(REGISTRY)[:4])}, ...)")
    parser.add_argument("fields", nargs="?", default="", help="the message's fields as a JSON object (default: {})")
    parser.add_argument("-n", "--count", type=int, default=1, help="publish this many times")
    parser.add_argument("--rate", type=float, default=10.0, help="messages per second when --count > 1")
    parser.add_argument("--wait-s", type=float, default=3.0, help="seconds to wait for a subscriber before the first message")

    def build(a):
        if "*" in a.key or "$" in a.key:
            raise ValueError(f"key {a.key!r}: publish on one key, not a pattern")
        cls = REGISTRY.get(a.schema)
        if cls is None:
            raise ValueError(f"no message schema {a.schema!r}; known: {', '.join(sorted(REGISTRY))}")
        _positive(a.rate, "rate")
        if a.count < 1:
            raise ValueError(f"--count {a.count}: at least 1")
        return message_from_json(cls, a.fields)

    args, msg = parse(parser, argv, build)
    setup_logging(args.log_level or "WARNING")
    with Bus(args.bus_config) as bus:
        pub = bus.publisher(args.key, type(msg), reliable=True)
        if not pub.wait_matched(args.wait_s):
            print(f"veg pub: no subscriber on {args.key} after {args.wait_s:g} s; publishing anyway", file=sys.stderr)
        for i in range(args.count):
            msg.header = Header.now(msg.header.frame_id, seq=i)
            pub.publish(msg, keep_header=True)
            if i + 1 < args.count:
                time.sleep(1.0 / args.rate)
        time.sleep(0.2)  # let the last one leave before the session closes
    print(f"published {args.count} {type(msg).SCHEMA} on {args.key}")
    return 0


def call_main(argv: list[str]) -> int:
    parser = service_parser("call", "Call a service's procedure and print its reply, e.g. "
                                    "veg call sim.reset '{\"task\": \"push-straight\", \"seed\": 3}' --rig robot.")
    parser.add_argument("procedure", nargs="?", default="", help="service.procedure (veg call --list names them)")
    parser.add_argument("request", nargs="?", default="", help="the request's fields as a JSON object (default: {})")
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the reply")
    parser.add_argument("--list", action="store_true", help="list every procedure with its request's fields")
    parser.add_argument("--full", action="store_true", help="print the whole reply, arrays too")

    def build(a):
        if a.list:
            return None
        if not a.procedure:
            raise ValueError("name a procedure (service.procedure), or --list")
        _positive(a.timeout, "timeout")
        proc = find_procedure(a.procedure)
        return proc, request_from_json(proc, a.request)

    args, built = parse(parser, argv, build)
    if args.list:
        for service, table in TABLES.items():
            for p in table:
                fields = [f.name for f in dataclasses.fields(p.request) if f.name != "header"]
                print(f"{service}.{p.name:<10} {p.request.__name__}({', '.join(fields)}) -> "
                      f"{' | '.join(c.__name__ for c in p.replies)}{'  [changes state]' if p.once else ''}  {p.help}")
        return 0
    setup_logging(args.log_level or "WARNING")
    proc, request = built
    with Bus(args.bus_config) as bus:
        try:
            reply = bus.call_procedure(args.rig, proc, request, timeout=args.timeout)
        except (RpcTimeout, RemoteError) as e:
            print(f"veg call: {e}", file=sys.stderr)
            return 1
    print(f"{proc.key(args.rig)} -> {type(reply).__name__} {repr(reply) if args.full else short_repr(reply)}")
    return 0
