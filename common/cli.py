"""The ``veg`` command: one entry point for every service and tool.

Each command lives in its own module and parses its own flags; this file only
dispatches (so ``veg <command> --help`` is each command's own help).
"""

from __future__ import annotations

import importlib
import json
import os
import signal
import sys
import threading
import time
from collections import deque

from common import registry
from common.bus import Bus, BusOpenError, RawSample
from common.messages import REGISTRY, DecodeError, decode, schema_of_encoding
from common.config import parse
from common.recording.info import info
from common.recording.recover import Recovered, recover
from common.service import parse_service_args, service_parser, setup_logging, stacks_on_usr1

# command -> ("module:function", one-line help), from the one registry of services and tools
COMMANDS: dict[str, tuple[str, str]] = {name: (c.target, c.help) for name, c in registry.commands().items()}


def _usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: veg <command> [flags]   (veg <command> --help for its flags; veg --version)", "", "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items()]
    return "\n".join(lines)


def _version() -> str:
    """The installed package's version, else pyproject.toml's (a checkout run with PYTHONPATH)."""
    from importlib import metadata
    from pathlib import Path

    try:
        return metadata.version("veg")
    except metadata.PackageNotFoundError:
        import tomllib

        with open(Path(__file__).resolve().parents[1] / "pyproject.toml", "rb") as f:
            return str(tomllib.load(f)["project"]["version"])


def key_expr(text: str) -> str:
    """argparse type of a key argument: a valid Zenoh key expression, else exit 2 naming why."""
    import argparse

    from common.bus_config import key_expr_problem

    reason = key_expr_problem(text)
    if reason is not None:
        raise argparse.ArgumentTypeError(f"{text!r} is not a Zenoh key expression ({reason}); e.g. veg/robot/**")
    return text


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    if argv[0] in ("-V", "--version", "version"):
        print(f"veg {_version()}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"veg: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module, func = COMMANDS[name][0].split(":")
    stacks_on_usr1()
    try:
        result = getattr(importlib.import_module(module), func)(rest)
    except KeyboardInterrupt:
        return 130
    except BusOpenError as e:  # no router, bad Zenoh config: a setup error, named, status 2
        print(f"veg {name}: error: {e}", file=sys.stderr)
        return 2
    return int(result or 0)


# --------------------------------------------------------------------------- info


def info_main(argv: list[str]) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="veg info", description="Summarise an MCAP recording, with the rest of its series (r.mcap, r.1.mcap, ...).")
    parser.add_argument("file")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args, inf = parse(parser, argv, lambda a: info(a.file))
    if args.json:
        print(json.dumps({
            "path": inf.path, "messages": inf.messages, "views": inf.views, "duration_s": inf.duration_s, "complete": inf.complete, "gaps": inf.gaps,
            "metadata": inf.metadata,
            "parts": [{"path": p.path, "messages": p.messages, "complete": p.complete, "stats": p.metadata.get("veg.recorder.stats")} for p in inf.parts],
            "channels": [{"key": c.key, "schema": c.schema, "count": c.count, "bytes": c.bytes, "rate_hz": c.rate_hz, "gaps": c.gaps, "view": c.view} for c in inf.channels],
        }))
        return 0
    print(f"file:      {inf.path}")
    for p in inf.parts if len(inf.parts) > 1 or not inf.complete else []:
        note = "" if p.complete else f"  CUT OFF (no summary; read up to its last complete chunk): `veg recover {p.path} OUT.mcap` makes a complete copy"
        print(f"  part:    {p.path}  {p.messages} messages{note}")
    print(f"messages:  {inf.messages}" + (f"  (and {inf.views} Foxglove view messages on the channels starting with /)" if inf.views else ""))
    print(f"gaps:      {inf.gaps} missing sequence numbers")
    print(f"duration:  {inf.duration_s:.3f} s")
    print(f"channels:  {len(inf.channels)}")
    if inf.channels:
        kw = max(len(c.key) for c in inf.channels)
        sw = max(len(c.schema or "-") for c in inf.channels)
        print(f"  {'key':<{kw}}  {'schema':<{sw}}  {'count':>7}  {'rate':>8}  {'MB':>8}  {'gaps':>6}")
        for c in inf.channels:
            print(f"  {c.key:<{kw}}  {c.schema or '-':<{sw}}  {c.count:>7}  {c.rate_hz:>6.1f}Hz  {c.bytes / 1e6:>8.2f}  {c.gaps:>6}")
    for name, data in inf.metadata.items():
        print(f"metadata {name}: {json.dumps(data)}")
    for p in inf.parts[1:]:
        if "veg.recorder.stats" in p.metadata:
            print(f"metadata veg.recorder.stats of {p.path}: {json.dumps(p.metadata['veg.recorder.stats'])}")
    return 0


def recover_main(argv: list[str]) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="veg recover", description="Rewrite a recording cut off mid-write (a killed recorder's) as a valid MCAP file "
                                     "with summary and index, keeping everything up to its last complete chunk.")
    parser.add_argument("file", help="the cut-off recording")
    parser.add_argument("out", help="the MCAP file to write (must not exist)")

    def checked(a) -> Recovered:
        if not a.out.endswith(".mcap"):
            raise ValueError(f"{a.out}: the recovered file's name must end in .mcap")
        return recover(a.file, a.out)

    args, got = parse(parser, argv, checked)
    if got.stopped:
        views = f" (and {got.views} Foxglove view messages)" if got.views else ""
        print(f"{args.out}: {got.messages} messages{views} on {got.channels} channels recovered; {args.file} stops there ({got.stopped})")
    else:
        print(f"{args.out}: {got.messages} messages on {got.channels} channels; {args.file} was complete, copied as it was")
    return 0


# --------------------------------------------------------------------------- echo / hz / list


def _summary(sample: RawSample, full: bool) -> str:
    parsed = schema_of_encoding(sample.encoding)
    if not parsed or parsed[0] not in REGISTRY:
        return f"{sample.key} [{sample.encoding or 'no encoding'}] {len(sample.payload)} bytes"
    try:
        msg = decode(sample.payload, REGISTRY[parsed[0]], key=sample.key)
    except DecodeError as e:
        return f"{sample.key} MALFORMED: {e}"
    text = repr(msg) if full else short_repr(msg)
    return f"{sample.key} {parsed[0]} {text}"


def short_repr(msg: object) -> str:
    import dataclasses

    import numpy as np

    parts = []
    for f in dataclasses.fields(msg):  # type: ignore[arg-type]
        v = getattr(msg, f.name)
        if isinstance(v, np.ndarray):
            parts.append(f"{f.name}={v.dtype}{list(v.shape)}" if v.size > 8 else f"{f.name}={np.round(v, 4).tolist()}")
        elif dataclasses.is_dataclass(v):
            parts.append(f"{f.name}=<{short_repr(v)}>")
        else:
            parts.append(f"{f.name}={v!r}")
    return " ".join(parts)


def stop_on_signals(stop: threading.Event) -> None:
    """Ctrl-C and SIGTERM set ``stop`` instead of raising KeyboardInterrupt at an arbitrary
    bytecode (inside a ``with lock:`` or a Zenoh call), which could leave the tool hanging."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())


def close_within(bus: Bus, timeout: float = 5.0) -> None:
    """Close ``bus``; a read-only tool that Ctrl-C stopped must exit, so if closing has not finished
    within ``timeout`` s it says so, with every thread's stack (where the close is stuck), and exits
    at once (seen in suite runs before Ctrl-C set an event: `veg hz` still alive 30 s after SIGINT;
    not reproduced since, see the root README's "The bus")."""
    import faulthandler

    t = threading.Thread(target=bus.close, name="bus-close", daemon=True)
    t.start()
    t.join(timeout)
    if t.is_alive():
        print(f"warning: the bus did not close within {timeout:g} s; exiting without waiting. Stacks:", file=sys.stderr, flush=True)
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        sys.stdout.flush()
        os._exit(0)


def echo_main(argv: list[str]) -> int:
    parser = service_parser("echo", "Print the messages on a key (a Zenoh key expression, e.g. veg/robot/**).")
    parser.add_argument("key", type=key_expr)
    parser.add_argument("-n", "--count", type=int, default=0, help="stop after this many messages")
    parser.add_argument("--full", action="store_true", help="print whole messages, arrays too")
    args = parse_service_args(parser, argv)
    setup_logging(args.log_level or "WARNING")
    done = threading.Event()
    seen = [0]

    def on(sample: RawSample) -> None:
        if args.count and seen[0] >= args.count:  # more may arrive while the bus closes: -n means n
            return
        print(_summary(sample, args.full), flush=True)
        seen[0] += 1
        if args.count and seen[0] >= args.count:
            done.set()

    stop_on_signals(done)
    bus = Bus(args.bus_config).open()
    try:
        # Said before the subscription starts printing, in one write: merged into one pipe with the
        # messages, it must not land inside one of their lines.
        sys.stderr.write(f"waiting for messages on {args.key} (Ctrl-C stops)\n")
        sys.stderr.flush()
        bus.subscribe(args.key, None, on, mode="reliable")
        done.wait()
    finally:
        close_within(bus)
    return 0


def hz_main(argv: list[str]) -> int:
    parser = service_parser("hz", "Measure the rate of messages on a key.")
    parser.add_argument("key", type=key_expr)
    parser.add_argument("--window", type=int, default=100, help="messages in the moving window")
    parser.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds")
    args = parse_service_args(parser, argv)
    setup_logging(args.log_level or "WARNING")
    times: deque[tuple[float, int]] = deque(maxlen=max(args.window, 2))
    lock = threading.Lock()

    def on(sample: RawSample) -> None:
        with lock:
            times.append((time.monotonic(), len(sample.payload)))

    start = time.monotonic()
    stop = threading.Event()
    stop_on_signals(stop)
    bus = Bus(args.bus_config).open()
    try:
        bus.subscribe(args.key, None, on, mode="reliable", history=False)  # a burst of cached samples is no rate
        while not stop.wait(1.0) and (not args.duration or time.monotonic() - start < args.duration):
            with lock:
                snap = list(times)
            line = hz_line(args.key, snap, time.monotonic())
            if line.endswith("stopped"):
                with lock:  # a stream that stopped starts a fresh window when it comes back
                    times.clear()
            print(line, flush=True)
    finally:
        close_within(bus)
    return 0


def hz_line(key: str, snap: list[tuple[float, int]], now: float) -> str:
    """One line of ``veg hz`` from (receive time, bytes) of the last messages. A stream silent
    for three of its mean gaps (at least 1 s) is reported as stopped, not at its last rate."""
    if len(snap) < 2:
        return f"{key}: no messages" if not snap or now - snap[-1][0] > 1.0 else f"{key}: 1 message"
    span = snap[-1][0] - snap[0][0]
    rate = (len(snap) - 1) / span if span > 0 else 0.0
    silent = now - snap[-1][0]
    if silent > max(3.0 * span / (len(snap) - 1), 1.0):
        return f"{key}: no messages for {silent:.1f} s (was {rate:.1f} Hz): stopped"
    gaps = [b[0] - a[0] for a, b in zip(snap, snap[1:])]
    mb = sum(n for _, n in snap[1:]) / span / 1e6 if span > 0 else 0.0
    return f"{key}: {rate:.1f} Hz  {mb:.1f} MB/s  min {min(gaps) * 1e3:.1f} ms  max {max(gaps) * 1e3:.1f} ms  window {len(snap)}"


def list_main(argv: list[str]) -> int:
    parser = service_parser("list", "List the live services of every rig, or of --rig (from their liveliness tokens).")
    parser.add_argument("--timeout", type=float, default=1.0)
    parser.add_argument("--json", action="store_true")
    args = parse_service_args(parser, argv)
    setup_logging(args.log_level or "WARNING")
    with Bus(args.bus_config) as bus:
        # Until its peers are found: none new for 1 s (none up at all: 3 s). Peers are found one by
        # one by gossip, and on a loaded host the gaps exceed 0.3 s (a too-short settle listed 2 of 3).
        bus.wait_peers(3.0, settle=1.0)
        tokens = bus.alive(args.rig if args.rig_given else None, timeout=args.timeout)
    if args.json:
        print(json.dumps([t.__dict__ for t in tokens]))
    elif not tokens:
        print("no live services")
    else:
        for t in tokens:
            print(f"{t.rig:<8} {t.service:<12} {t.instance}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
