"""What every service process shares: flags, logging, malloc tuning, the bus, a liveliness token, clean shutdown.

A service's ``__main__.py`` is wiring only (the template: README "Layout")::

    def main(argv=None) -> int:
        parser = service_parser("sim", "The simulated workspace.")
        add_dataclass_arguments(parser, SimConfig)
        args, config = parse(parser, argv, lambda a: dataclass_from_args(SimConfig, a))  # bad values: exit 2
        node = SimNode(config)                                  # built before the runtime starts
        with ServiceRuntime.from_args("sim", args) as rt:
            served = rt.serve(SIM, SimService(node, ...))       # the service's table of procedures
            rt.wait()
        return 0

A frame -> message service (objects, hands, descriptors) runs its :class:`~common.perception.Perception`
instead of serving a table: ``rt.perceive(svc, keys.camera_rgbd(rt.rig, cam), out_key)``.

SIGINT and SIGTERM set :attr:`ServiceRuntime.stop`; leaving the ``with`` block closes
every subscription, queryable, token and the session, so nothing is left hanging. SIGUSR1 writes
every thread's stack to stderr and the service goes on (``kill -USR1 <pid>``: where a stuck
service waits).
"""

from __future__ import annotations

import argparse
import ctypes
import faulthandler
import logging
import os
import signal
import socket
import sys
import threading
import time
from types import FrameType
from typing import Any

from common.bus import Bus, BusConfig, BusOpenError, Served
from common.config import parse  # noqa: F401 - re-exported: a service's __main__ takes it from here
from common.liveliness import watch_alive  # noqa: F401 - re-exported (services used it from here)
from common.perception import Perception
from common.procedures import Procedures

LOG_FORMAT = "%(asctime)s.%(msecs)03d %(levelname).1s %(name)s: %(message)s"


def tune_malloc() -> bool:
    """Fix glibc's malloc thresholds for a process that moves megabyte frames; True if tuned.

    glibc raises its mmap threshold as large blocks are freed, so whether a 1.5 MB frame
    comes from the heap or from fresh pages (and their page faults) depends on what the
    process allocated before. Measured here between two processes, the same veg publisher
    ran at 2,200 frames/s or at 900 frames/s depending only on what ran earlier in the
    process. Fixed thresholds keep frames on the heap: 32 MiB for mmap, 128 MiB kept before
    trimming. ``VEG_MALLOC_TUNING=0`` leaves malloc alone.

    Process-wide, so called by the service runtime at start-up (and by the benchmarks'
    processes), never at import.
    """
    if os.environ.get("VEG_MALLOC_TUNING", "1") == "0" or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        libc.mallopt(m_mmap_threshold, 32 << 20)
        libc.mallopt(m_trim_threshold, 128 << 20)
    except (OSError, AttributeError):  # not glibc (musl, say): nothing to tune
        return False
    return True


def stacks_on_usr1() -> bool:
    """``kill -USR1 <pid>`` writes every thread's stack to stderr and the process goes on (where a
    stuck process waits). False where stderr is no file (a test capturing it) or off the main thread."""
    if threading.current_thread() is not threading.main_thread():
        return False
    try:
        faulthandler.register(signal.SIGUSR1, file=sys.stderr, all_threads=True, chain=False)
    except (AttributeError, ValueError, OSError):  # io.UnsupportedOperation is an OSError and a ValueError
        return False
    return True


def setup_logging(level: str | None = None) -> None:
    logging.basicConfig(
        level=(level or os.environ.get("VEG_LOG", "INFO")).upper(),
        format=LOG_FORMAT,
        datefmt="%H:%M:%S",
        stream=sys.stderr,
        force=True,
    )


def default_instance() -> str:
    host = socket.gethostname().split(".")[0].lower() or "host"
    clean = "".join(c if c.isalnum() or c in "-_" else "-" for c in host).strip("-_") or "host"
    return f"{clean}-{os.getpid()}"


class HelpFormatter(argparse.HelpFormatter):
    """argparse's, but lines are not broken inside hyphenated names (``stack-simple``, ``--init-var-scale``)."""

    def _split_lines(self, text: str, width: int) -> list[str]:
        import textwrap

        return textwrap.wrap(self._whitespace_matcher.sub(" ", text).strip(), width, break_on_hyphens=False)

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        import textwrap

        return textwrap.fill(self._whitespace_matcher.sub(" ", text).strip(), width, initial_indent=indent,
                             subsequent_indent=indent, break_on_hyphens=False)


def service_parser(name: str, description: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=f"veg {name}", description=description, formatter_class=HelpFormatter)
    parser.add_argument("--rig", default=None, help="workspace: demo or robot (default: robot, or VEG_RIG)")
    parser.add_argument("--instance", default=None, help="instance name for liveliness (default: <host>-<pid>)")
    parser.add_argument("--log-level", default=None, help="DEBUG, INFO, WARNING (default: INFO, or VEG_LOG)")
    BusConfig.add_arguments(parser)
    return parser


def parse_service_args(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """Parse and check the common flags only (see :func:`parse`)."""
    return parse(parser, argv)[0]


class ServiceRuntime:
    """The running process of one service."""

    def __init__(self, service: str, rig: str, bus_config: BusConfig, instance: str | None = None):
        tune_malloc()  # before the bus moves its first frame
        self.service, self.rig = service, rig
        self.instance = instance or default_instance()
        if bus_config.certs and not bus_config.role:  # the certificate of this service's role
            import dataclasses

            from common.security import check_certs

            try:
                check_certs(bus_config.certs, service)
            except ValueError as e:  # a setup error, before any work: named, status 2
                print(f"veg {service}: error: {e}", file=sys.stderr)
                raise SystemExit(2) from None
            bus_config = dataclasses.replace(bus_config, role=service)
        self.bus = Bus(bus_config)
        self.stop = threading.Event()
        self.log = logging.getLogger(f"veg.{service}")
        self._previous: dict[int, Any] = {}
        self._alive = False
        self._usr1 = False
        self.failed = False  # a thread started by every() died

    @classmethod
    def from_args(cls, service: str, args: argparse.Namespace) -> "ServiceRuntime":
        setup_logging(args.log_level)
        return cls(service, args.rig, args.bus_config, args.instance)

    def __enter__(self) -> "ServiceRuntime":
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._on_signal)
            self._usr1 = stacks_on_usr1()
        try:
            self.bus.open()
        except BusOpenError as e:  # no router, bad Zenoh config: one named line, status 2, no traceback
            for sig, handler in self._previous.items():
                signal.signal(sig, handler)
            print(f"veg {self.service}: error: {e}", file=sys.stderr)
            raise SystemExit(2) from None
        return self

    def ready(self) -> None:
        """Declare the liveliness token: call once the service's procedures and streams are declared
        (:meth:`wait` does it if the service has not)."""
        if not self._alive:
            self.bus.declare_alive(self.rig, self.service, self.instance)
            self._alive = True
            self.log.info("up: rig=%s instance=%s bus=%s", self.rig, self.instance, self.bus.config.mode)

    def serve(self, procedures: Procedures, service: Any) -> list[Served]:
        """Serve every procedure of the table with the method of the same name on ``service``
        (declared request and reply types, once-only where the table says so)."""
        return [self.bus.serve_procedure(self.rig, p, getattr(service, p.name)) for p in procedures]

    def perceive(self, pipeline: Perception, source_key: str, out_key: str, stats_every: float = 10.0, membership: bool = False) -> None:
        """Run a frame -> message pipeline until stopped: its frames from ``source_key`` (raw, every
        one handed over, so the replica filter sees them all), its messages on ``out_key`` with the
        source frame's header, one worker thread, ``rt.ready()``, the stats logged now and then.
        ``membership``: the replica index and count follow the live instances of this service on this
        rig (their liveliness tokens), so copies started without numbers split the frames."""
        if membership:
            live: set[str] = set()
            lock = threading.Lock()

            def on_token(tok, alive: bool) -> None:
                if tok.service != self.service or tok.rig != self.rig:
                    return
                with lock:
                    (live.add if alive else live.discard)(tok.instance)
                    changed = pipeline.set_membership(list(live), self.instance)
                if changed:
                    self.log.info("replica %d of %d (by membership: %s)", changed[0], changed[1], ", ".join(sorted(live)))

            self._owned_watch = self.bus.watch_alive(on_token, rig=self.rig)
        pub = self.bus.publisher(out_key, pipeline.output)
        self.bus.subscribe(source_key, None, pipeline.offer, mode="reliable", capacity=64, history=False)
        worker = threading.Thread(target=pipeline.run, args=(lambda m: pub.publish(m, keep_header=True), self.stop),
                                  name=self.service, daemon=True)
        worker.start()
        self.wait(stats_every=stats_every, stats=pipeline.stats)
        worker.join(timeout=2.0)

    def every(self, period_s: float, fn: Any, name: str) -> threading.Thread:
        """Call ``fn()`` every ``period_s`` s on a thread until stopped. If it raises, the error is
        logged and the whole service stops (:attr:`failed`: its ``main`` exits 1 and a supervisor
        restarts it): a dead thread must not leave a zombie with a live token."""
        def loop() -> None:
            try:
                while not self.stop.wait(period_s):
                    fn()
            except Exception:  # noqa: BLE001 - any error ends the service, loudly
                self.log.exception("%s failed: stopping the service (its supervisor restarts it)", name)
                self.failed = True
                self.stop.set()

        t = threading.Thread(target=loop, name=name, daemon=True)
        t.start()
        return t

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        self.log.info("%s: stopping", signal.Signals(signum).name)
        self.stop.set()

    def wait(self, stats_every: float = 0.0, stats: Any = None) -> None:
        """Block until SIGINT/SIGTERM (or :attr:`stop` is set); log ``stats()`` now and then."""
        self.ready()
        last = time.monotonic()
        while not self.stop.wait(0.2):
            if stats_every and stats is not None and time.monotonic() - last > stats_every:
                last = time.monotonic()
                self.log.info("%s", stats())

    def __exit__(self, *exc: Any) -> None:
        self.bus.close()
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        if self._usr1:
            faulthandler.unregister(signal.SIGUSR1)
        self.log.info("down")
