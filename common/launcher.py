"""veg up: start services as separate processes, prefix their logs, restart crashes, stop all on Ctrl-C.

    veg up sim camera recorder
    veg up sim camera --args camera="--source folder --folder ../shared/data/real/rgbd/tum_via_open3d"
    veg up sim@demo sim@robot        # one simulator per rig

A service that exits with status 2 (a bad flag or config) is not restarted: the
launcher stops everything and says which one failed. Any other non-zero exit is a
crash: the service is restarted after a delay that doubles with each crash, as long as it
crashed at most ``--max-restarts`` times within the last ``--restart-window`` seconds (like
systemd's StartLimitBurst / StartLimitIntervalSec): a service that stays up for a window
starts afresh, with the first delay again.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common import keys
from common.bus_config import BusConfig
from common.config import parse
from common.registry import BUILT, PLANNED, REPLICATED

# The processes `veg up` can start, and those planned, from the one registry (common/registry.py).
SERVICES = BUILT
# Services that may be named more than once (replicas sharing one stream): the copies are
# labelled NAME.0, NAME.1 ... and get VEG_REPLICA / VEG_REPLICAS in their environment.
REPLICABLE = REPLICATED
USAGE_ERROR = 2


@dataclass
class Child:
    name: str
    argv: list[str]
    env: dict[str, str]
    proc: subprocess.Popen | None = None
    restarts: int = 0  # over the whole run
    crashes: deque = field(default_factory=deque)  # monotonic times of the crashes within the window
    next_start: float = 0.0
    finished: bool = False
    reader: threading.Thread | None = field(default=None, repr=False)


def log_name(name: str) -> str:
    """The log file's stem for a child named ``name`` (``sim@demo`` -> ``sim@demo``, no path parts)."""
    return "".join(ch if ch.isalnum() or ch in "@-_." else "_" for ch in name) or "up"


def parse_spec(spec: str) -> tuple[str, str | None]:
    """``sim@demo`` -> (``sim``, ``demo``); ``camera`` -> (``camera``, None)."""
    name, _, rig = spec.partition("@")
    if name in PLANNED:
        raise ValueError(f"service {name!r} is not built yet (planned: {', '.join(PLANNED)})")
    if name not in SERVICES:
        raise ValueError(f"unknown service {name!r}; services: {', '.join(SERVICES)}")
    if rig:
        keys.check_rig(rig)
    return name, rig or None


class Launcher:
    """Runs ``children``; a crash is restarted after ``restart_delay_s`` x 2^(crashes in the window - 1)
    (at most ``max_delay_s``) unless more than ``max_restarts`` crashes fall within ``restart_window_s``.

    ``stop_all_on_failure`` False: a service that gives up (or rejects its flags) is reported in
    :attr:`gave_up` and the others go on (``veg imitate``'s workers); True (``veg up``): it stops them all.
    """

    def __init__(self, children: list[Child], *, restart: bool = True, max_restarts: int = 5, out=sys.stdout,
                 restart_window_s: float = 60.0, restart_delay_s: float = 1.0, max_delay_s: float = 30.0,
                 stop_all_on_failure: bool = True, log_dir: str | None = None):
        if restart_window_s <= 0 or restart_delay_s < 0 or max_delay_s < restart_delay_s or max_restarts < 0:
            raise ValueError(f"restart window {restart_window_s:g} s (> 0), delay {restart_delay_s:g} s (>= 0, <= max {max_delay_s:g} s), max restarts {max_restarts} (>= 0)")
        self.children, self.restart, self.max_restarts, self.out = children, restart, max_restarts, out
        self.restart_window_s, self.restart_delay_s, self.max_delay_s = restart_window_s, restart_delay_s, max_delay_s
        self.stop_all_on_failure = stop_all_on_failure
        self.gave_up: dict[str, str] = {}
        self.stop = threading.Event()
        self.failed: str | None = None
        self._print_lock = threading.Lock()
        self._width = max((len(c.name) for c in children), default=4)
        self.log_dir = Path(log_dir) if log_dir else None
        self._logs: dict[str, Any] = {}
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)

    def _say(self, name: str, line: str) -> None:
        with self._print_lock:
            self.out.write(f"{name:>{self._width}} | {line.rstrip()}\n")
            self.out.flush()
            if self.log_dir is not None:  # one file per service (and up.log for the launcher's own lines)
                f = self._logs.get(name)
                if f is None:
                    f = self._logs[name] = open(self.log_dir / f"{log_name(name)}.log", "a", encoding="utf-8", buffering=1)
                f.write(line.rstrip() + "\n")

    def _start(self, c: Child) -> None:
        c.proc = subprocess.Popen(
            c.argv, env=c.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            text=True, bufsize=1, start_new_session=True,
        )
        c.reader = threading.Thread(target=self._pump, args=(c, c.proc), daemon=True)
        c.reader.start()
        self._say("up", f"started {c.name} (pid {c.proc.pid}): {shlex.join(c.argv[2:])}")

    def _pump(self, c: Child, proc: subprocess.Popen) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            self._say(c.name, line)

    def run(self) -> int:
        try:
            for c in self.children:
                self._start(c)
            while not self.stop.is_set():
                self._check()
                if all(c.finished for c in self.children):
                    break
                self.stop.wait(0.2)
            self.shutdown()
            if self.failed:
                self._say("up", f"stopped: {self.failed}")
                return 1
            return 0
        finally:
            with self._print_lock:
                for f in self._logs.values():
                    f.close()
                self._logs.clear()

    def _check(self) -> None:
        now = time.monotonic()
        for c in self.children:
            if c.finished:
                continue
            if c.proc is None:  # waiting to be restarted
                if now >= c.next_start:
                    self._start(c)
                continue
            code = c.proc.poll()
            if code is None:
                continue
            if c.reader is not None:
                c.reader.join(timeout=1.0)
            if code == 0:
                self._say("up", f"{c.name} finished")
                c.finished = True
            elif code == USAGE_ERROR:
                self._give_up(c, f"{c.name} rejected its flags or config (exit 2); fix them and run again")
            else:
                while c.crashes and now - c.crashes[0] > self.restart_window_s:
                    c.crashes.popleft()  # healthy for a window since: forgotten
                if not self.restart or len(c.crashes) >= self.max_restarts:
                    n = len(c.crashes) + 1
                    within = f", {n} crash{'es' if n > 1 else ''} within {self.restart_window_s:g} s" if self.restart else ""
                    self._give_up(c, f"{c.name} exited with status {code}" + (f" after {c.restarts} restarts" if c.restarts else "") + within)
                    continue
                c.crashes.append(now)
                c.restarts += 1
                delay = min(self.restart_delay_s * 2.0 ** (len(c.crashes) - 1), self.max_delay_s)
                self._say("up", f"{c.name} crashed (status {code}); restart in {delay:g} s "
                                f"({len(c.crashes)}/{self.max_restarts} within {self.restart_window_s:g} s, {c.restarts} in all)")
                c.proc, c.next_start = None, now + delay

    def failure(self) -> str | None:
        """What gave up (children that rejected their flags or crashed too often), None while all run."""
        return self.failed or "; ".join(self.gave_up.values()) or None

    def _give_up(self, c: Child, why: str) -> None:
        c.finished = True
        self.gave_up[c.name] = why
        if self.stop_all_on_failure:
            self.failed = why
            self.stop.set()
        else:
            self._say("up", f"gave up: {why}")

    def shutdown(self, grace_s: float = 5.0) -> None:
        running = [c for c in self.children if c.proc is not None and c.proc.poll() is None]
        for c in running:
            try:
                os.killpg(c.proc.pid, signal.SIGTERM)  # type: ignore[union-attr]
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace_s
        for c in running:
            try:
                c.proc.wait(timeout=max(deadline - time.monotonic(), 0.01))  # type: ignore[union-attr]
            except subprocess.TimeoutExpired:
                self._say("up", f"{c.name} did not stop in {grace_s:g} s: killing it")
                os.killpg(c.proc.pid, signal.SIGKILL)  # type: ignore[union-attr]
                c.proc.wait()  # type: ignore[union-attr]
        for c in running:
            if c.reader is not None:
                c.reader.join(timeout=1.0)


@contextlib.contextmanager
def launched(children: list[Child], *, join_s: float = 30.0, **kw) -> Iterator[Launcher]:
    """Run ``Launcher(children, **kw)`` on a thread for the ``with`` block; on leaving it, stop every
    child and wait (up to ``join_s``) until they are down. ``launcher.failure()`` says what gave up."""
    launcher = Launcher(children, **kw)
    thread = threading.Thread(target=launcher.run, name="launcher", daemon=True)
    thread.start()
    try:
        yield launcher
    finally:
        launcher.stop.set()
        thread.join(timeout=join_s)


def build_children(specs: list[str], extra: dict[str, list[str]], bus: BusConfig) -> list[Child]:
    children, names = [], set()
    count = {s: specs.count(s) for s in specs}
    seen: dict[str, int] = {}
    for spec in specs:
        name, rig = parse_spec(spec)
        label = f"{name}@{rig}" if rig else name
        replica = {}
        if count[spec] > 1 and name in REPLICABLE:
            i = seen[spec] = seen.get(spec, -1) + 1
            replica = {"VEG_REPLICA": str(i), "VEG_REPLICAS": str(count[spec])}
        if label in names and not replica:
            raise ValueError(f"service {label} named twice")
        names.add(label)
        argv = [sys.executable, "-m", SERVICES[name], *extra.get(label, extra.get(name, []))]
        if rig:
            argv += ["--rig", rig]
        env = {**os.environ, **bus.to_env(), "PYTHONUNBUFFERED": "1", **replica}
        children.append(Child(f"{label}.{replica['VEG_REPLICA']}" if replica else label, argv, env))
    unknown = set(extra) - names - {n.partition("@")[0] for n in names}
    if unknown:
        raise ValueError(f"--args for {', '.join(sorted(unknown))}, which is not started")
    return children


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="veg up", description=__doc__.split("\n\n")[0].removeprefix("veg up: ").capitalize(),
                                     epilog="services: " + ", ".join(SERVICES))
    parser.add_argument("services", nargs="+", metavar="SERVICE[@RIG]")
    parser.add_argument("--args", action="append", default=[], metavar='NAME="FLAGS"', help="flags for one service (repeatable)")
    parser.add_argument("--no-restart", action="store_true", help="do not restart crashed services")
    parser.add_argument("--max-restarts", type=int, default=5, help="crashes of one service within --restart-window that are restarted (default 5)")
    parser.add_argument("--restart-window", type=float, default=60.0, metavar="S", help="seconds over which crashes are counted (default 60)")
    parser.add_argument("--restart-delay", type=float, default=1.0, metavar="S", help="delay before the first restart, doubled for each further crash in the window (default 1)")
    parser.add_argument("--log-dir", default=None, metavar="DIR", help="also write each service's lines to DIR/<service>.log "
                        "(and the launcher's to DIR/up.log); `veg logs SERVICE --log-dir DIR` shows them")
    BusConfig.add_arguments(parser)

    def build(a) -> Launcher:
        extra: dict[str, list[str]] = {}
        for item in a.args:
            name, sep, flags = item.partition("=")
            if not sep:
                raise ValueError(f"--args {item!r}: expected NAME=\"FLAGS\"")
            extra[name] = shlex.split(flags)
        return Launcher(build_children(a.services, extra, a.bus_config), restart=not a.no_restart, max_restarts=a.max_restarts,
                        restart_window_s=a.restart_window, restart_delay_s=a.restart_delay, log_dir=a.log_dir)

    _, launcher = parse(parser, argv, build)

    def on_signal(signum: int, _frame: object) -> None:
        launcher._say("up", f"{signal.Signals(signum).name}: stopping all")
        launcher.stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return launcher.run()
