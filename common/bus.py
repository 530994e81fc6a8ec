"""The project's thin layer over a Zenoh session: typed publishers, subscribers, RPC, liveliness.

* :class:`BusConfig` says how to join the network: peer mode on loopback by default (the
  first process binds the rendezvous port, the others connect to it and find each other
  by gossip; no router needed), explicit listen/connect endpoints, multicast scouting
  off unless asked, client mode to a ``zenohd`` router for several hosts, or a whole
  Zenoh config file (``ZENOH_CONFIG``).
* :class:`Subscription` never does work inside Zenoh's callback (its docs forbid blocking
  there): the callback only queues the sample, a thread of ours decodes it and calls the
  handler. Two delivery modes: ``latest`` (a ring of one, for frames into detectors:
  older frames are overwritten and counted) and ``reliable`` (a bounded FIFO, for
  commands and recording: overflow is counted, never blocks the bus).
* A malformed payload is counted, logged once in a while, and dropped; the subscription
  goes on.
* RPC over queryables: :meth:`Bus.serve` and :meth:`Bus.call`, with timeouts and error
  replies that carry the remote exception's type and text. Every call carries a request id
  (the query's attachment); a procedure served with ``once=True`` (step, reset: anything that
  changes state) runs at most once per id and answers a repeat with its first reply.
* Nothing that observes may hold up the control loop: publishers drop on congestion unless
  asked to block (``block=True``: replay, benchmarks). Low-rate streams that must not be missed
  are published with ``history=N`` (a ``zenoh.ext`` AdvancedPublisher keeping the last N
  samples); ``reliable`` subscriptions are AdvancedSubscribers that fetch that history when
  they join late and ask for samples they detect as missed.
"""

from __future__ import annotations

import argparse
import collections
import logging
import os
import threading
import time
import uuid
from datetime import timedelta
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic

import zenoh
import zenoh.ext as zext

from common import keys
from common.messages import DecodeError, M, Message, RpcError, decode, encode

log = logging.getLogger("veg.bus")


DEFAULT_PORT = 7447
RECOVERY_PERIOD_S = 1.0  # how often a reliable subscription asks AdvancedPublishers for samples it missed
SETTLE_S = 0.1  # how long the set of peers must stay the same before a matched publisher sends
ONCE_MEMORY = 256  # replies a once-only procedure keeps to answer repeated requests
MODES = ("peer", "client")


class BusError(RuntimeError):
    """The bus could not do what was asked (bad config, no reply, remote failure)."""


class BusOpenError(BusError):
    """The session could not be opened (no router in client mode, a bad Zenoh config): a setup
    error, reported in one line with exit status 2 by the ``veg`` commands."""


class RpcTimeout(BusError):
    """No reply in time: either no service answers the key (``absent``) or it is up but did not
    reply within the timeout (slow, stopped or cut off). ``service`` names it."""

    def __init__(self, key: str, service: str, timeout: float, absent: bool, detail: str = ""):
        self.key, self.service, self.timeout, self.absent = key, service, timeout, absent
        if absent:
            text = f"{service}: no service answers {key} within {timeout:g} s: is that service running? (`veg list`)"
        else:
            text = f"{service}: no reply from {key} within {timeout:g} s: the service is up but slow or stopped{detail}"
        super().__init__(text)


def service_of(key: str) -> str:
    """``sim@robot`` for ``veg/robot/@rpc/sim/step``; the key itself when it is not an RPC key."""
    parts = key.split("/")
    if len(parts) == 5 and parts[0] == keys.ROOT and parts[2] == keys.RPC:
        return f"{parts[3]}@{parts[1]}"
    return key


class _LogThrottle:
    """One log line per kind of event, then at most one every ``every`` seconds with a count of the
    ones not logged: a stream of the same failure must not flood the log."""

    def __init__(self, logger: logging.Logger, every: float = 5.0):
        self._log, self._every = logger, every
        self._last: dict[str, tuple[float, int]] = {}
        self._lock = threading.Lock()

    def __call__(self, kind: str, level: int, msg: str, *args: Any, exc_info: bool = False) -> bool:
        now = time.monotonic()
        with self._lock:
            last, hidden = self._last.get(kind, (None, 0))
            if last is not None and now - last < self._every:
                self._last[kind] = (last, hidden + 1)
                return False
            self._last[kind] = (now, 0)
        if hidden:
            msg += f" ({hidden} more like it in the last {now - last:.0f} s)"
        self._log.log(level, msg, *args, exc_info=exc_info and last is None)
        return True


class RemoteError(BusError):
    """The remote procedure raised; ``kind`` is its exception type."""

    def __init__(self, key: str, kind: str, text: str):
        self.key, self.kind, self.text = key, kind, text
        super().__init__(f"{key}: {kind}: {text}")


# --------------------------------------------------------------------------- config


def _check_endpoint(ep: str) -> str:
    proto, sep, addr = ep.partition("/")
    if not sep or proto not in ("tcp", "udp", "tls", "quic", "unixsock-stream", "ws") or not addr:
        raise ValueError(f"bad endpoint {ep!r}: expected <proto>/<address>, e.g. tcp/127.0.0.1:7447")
    return ep


@dataclass(frozen=True)
class BusConfig:
    """How a process joins the Zenoh network."""

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    port: int = DEFAULT_PORT  # loopback rendezvous port of the peer default
    multicast: bool = False
    config_file: str | None = None
    shared_memory: bool = True

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"bus mode {self.mode!r}: expected one of {', '.join(MODES)}")
        if not 0 < self.port < 65536:
            raise ValueError(f"bus port {self.port} is out of range 1-65535")
        for ep in (*self.connect, *self.listen):
            _check_endpoint(ep)
        if self.config_file is not None and not os.path.isfile(self.config_file):
            raise ValueError(f"Zenoh config file {self.config_file!r} does not exist")

    # -- building -----------------------------------------------------------

    @classmethod
    def from_env(cls, env: dict[str, str] | None = None, **overrides: Any) -> "BusConfig":
        """Settings from ``VEG_BUS_MODE``, ``VEG_BUS_CONNECT``/``VEG_BUS_LISTEN`` (comma-separated),
        ``VEG_BUS_PORT``, ``VEG_BUS_MULTICAST`` (1/0), ``VEG_BUS_SHM`` (1/0) and ``ZENOH_CONFIG``;
        ``overrides`` (not None) win."""
        env = dict(os.environ if env is None else env)
        split = lambda s: tuple(p.strip() for p in s.split(",") if p.strip())  # noqa: E731
        flag = lambda name, s: _parse_flag(name, s)  # noqa: E731
        values: dict[str, Any] = {}
        if "VEG_BUS_MODE" in env:
            values["mode"] = env["VEG_BUS_MODE"]
        if "VEG_BUS_CONNECT" in env:
            values["connect"] = split(env["VEG_BUS_CONNECT"])
        if "VEG_BUS_LISTEN" in env:
            values["listen"] = split(env["VEG_BUS_LISTEN"])
        if "VEG_BUS_PORT" in env:
            try:
                values["port"] = int(env["VEG_BUS_PORT"])
            except ValueError:
                raise ValueError(f"VEG_BUS_PORT={env['VEG_BUS_PORT']!r} is not a port number") from None
        if "VEG_BUS_MULTICAST" in env:
            values["multicast"] = flag("VEG_BUS_MULTICAST", env["VEG_BUS_MULTICAST"])
        if "VEG_BUS_SHM" in env:
            values["shared_memory"] = flag("VEG_BUS_SHM", env["VEG_BUS_SHM"])
        if env.get("ZENOH_CONFIG"):
            values["config_file"] = env["ZENOH_CONFIG"]
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)

    @staticmethod
    def add_arguments(parser: argparse.ArgumentParser) -> None:
        g = parser.add_argument_group("bus", "how to join the Zenoh network (defaults from VEG_BUS_* and ZENOH_CONFIG)")
        g.add_argument("--mode", choices=MODES, help="peer (default, no router needed) or client of a zenohd router")
        g.add_argument("--connect", action="append", metavar="ENDPOINT", help="endpoint to connect to, e.g. tcp/10.0.0.2:7447 (repeatable)")
        g.add_argument("--listen", action="append", metavar="ENDPOINT", help="endpoint to listen on (repeatable)")
        g.add_argument("--bus-port", type=int, dest="bus_port", help=f"loopback rendezvous port of the peer default ({DEFAULT_PORT})")
        g.add_argument("--multicast", action="store_true", default=None, help="turn on multicast scouting")
        g.add_argument("--zenoh-config", dest="zenoh_config", help="a Zenoh JSON5 config file")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "BusConfig":
        return cls.from_env(
            mode=args.mode,
            connect=tuple(args.connect) if args.connect else None,
            listen=tuple(args.listen) if args.listen else None,
            port=args.bus_port,
            multicast=args.multicast,
            config_file=args.zenoh_config,
        )

    def to_env(self) -> dict[str, str]:
        """The environment that gives a child process this same config."""
        env = {
            "VEG_BUS_MODE": self.mode,
            "VEG_BUS_PORT": str(self.port),
            "VEG_BUS_MULTICAST": "1" if self.multicast else "0",
            "VEG_BUS_SHM": "1" if self.shared_memory else "0",
        }
        if self.connect:
            env["VEG_BUS_CONNECT"] = ",".join(self.connect)
        if self.listen:
            env["VEG_BUS_LISTEN"] = ",".join(self.listen)
        if self.config_file:
            env["ZENOH_CONFIG"] = self.config_file
        return env

    def zenoh_config(self) -> zenoh.Config:
        import json

        conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        rendezvous = f"tcp/127.0.0.1:{self.port}"
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast))
        if self.mode == "peer":
            listen = list(self.listen) or [rendezvous, "tcp/127.0.0.1:0"]
            connect = list(self.connect) or ([] if self.listen else [rendezvous])
        else:
            listen, connect = list(self.listen), list(self.connect) or [rendezvous]
        if listen or not self.config_file:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
            # The rendezvous port is taken by whichever process came first: not an error.
            conf.insert_json5("listen/exit_on_failure", "false")
        if connect or not self.config_file:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
            conf.insert_json5("connect/exit_on_failure", "false")
            conf.insert_json5("connect/timeout_ms", "0")
        conf.insert_json5("transport/shared_memory/enabled", json.dumps(self.shared_memory))
        return conf


def _parse_flag(name: str, s: str) -> bool:
    low = s.strip().lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off", ""):
        return False
    raise ValueError(f"{name}={s!r}: expected 1 or 0")


# --------------------------------------------------------------------------- data types


@dataclass
class RawSample:
    """A received sample before decoding: what the recorder stores."""

    key: str
    payload: bytes
    encoding: str
    recv_ns: int


@dataclass
class SubscriptionStats:
    received: int = 0
    delivered: int = 0
    malformed: int = 0
    overwritten: int = 0  # latest mode: older samples replaced before they were handled
    dropped: int = 0  # reliable mode: queue full
    handler_errors: int = 0
    missed: int = 0  # samples Zenoh saw missing from an AdvancedPublisher and could not recover

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class _Worker:
    """One thread handing queued items to ``handle`` in order. :meth:`offer` never blocks: when
    ``capacity`` items wait, it replaces the oldest (``overwrite``) or refuses the new one."""

    def __init__(self, name: str, handle: Callable[[Any], None], capacity: int | None = None, overwrite: bool = False):
        self._handle, self._capacity, self._overwrite = handle, capacity, overwrite
        self._queue: collections.deque[Any] = collections.deque()
        self._cond = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def offer(self, item: Any) -> str:
        """``"queued"``, ``"overwrote"`` (an older item was dropped for it) or ``"full"`` (refused)."""
        with self._cond:
            outcome = "queued"
            if self._capacity is not None and len(self._queue) >= self._capacity:
                if not self._overwrite:
                    return "full"
                self._queue.popleft()
                outcome = "overwrote"
            self._queue.append(item)
            self._cond.notify()
            return outcome

    def pending(self) -> int:
        with self._cond:
            return len(self._queue)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._queue and not self._closed:
                    self._cond.wait()
                if not self._queue:
                    return
                item = self._queue.popleft()
            self._handle(item)

    def close(self) -> None:
        """Hand over what is queued, then stop."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=10.0)


class Publisher(Generic[M]):
    """Publishes messages of one type on one key; numbers them with ``header.seq``.

    ``zpub`` is a plain or an advanced (``zenoh.ext``) publisher; ``matcher`` a plain publisher
    on the same key that only answers :attr:`matched` (AdvancedPublisher has no matching status)."""

    def __init__(self, zpub: Any, key: str, cls: type[M] | None, matcher: zenoh.Publisher | None = None,
                 peers: Callable[[], set[str]] | None = None):
        self._pub, self.key, self.cls = zpub, key, cls
        self._peers = peers
        self._matcher = matcher or zpub
        self._encoding = zenoh.Encoding(cls.encoding()) if cls else None
        self.seq = 0

    def publish(self, msg: M) -> None:
        if self.cls is not None and not isinstance(msg, self.cls):
            raise TypeError(f"publisher on {self.key} takes {self.cls.__name__}, got {type(msg).__name__}")
        msg.header.seq = self.seq
        self.seq += 1
        self._pub.put(encode(msg), encoding=self._encoding or zenoh.Encoding(msg.encoding()))

    def put_raw(self, payload: bytes, encoding: str) -> None:
        """Publish an already encoded payload as it is (replay)."""
        self._pub.put(payload, encoding=zenoh.Encoding(encoding))
        self.seq += 1

    @property
    def matched(self) -> bool:
        """Whether any subscriber matches. (``matching_status`` itself is always truthy.)"""
        return bool(self._matcher.matching_status.matching)

    def wait_matched(self, timeout: float) -> bool:
        """Wait until a subscriber matches, then until the session's set of peers has been still
        for :data:`SETTLE_S`: a session just opened finds the other peers one by one (gossip), and
        a message sent on the first match would miss the subscribers of peers not linked yet."""
        deadline = time.monotonic() + timeout
        while not self.matched:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        if self._peers is not None:
            seen, still_since = self._peers(), time.monotonic()
            while time.monotonic() - still_since < SETTLE_S and time.monotonic() < deadline:
                time.sleep(0.005)
                now = self._peers()
                if now != seen:
                    seen, still_since = now, time.monotonic()
        return True

    def close(self) -> None:
        self._pub.undeclare()
        if self._matcher is not self._pub:
            self._matcher.undeclare()


class Subscription(Generic[M]):
    """Queues samples from Zenoh's callback and hands them, decoded, to ``handler`` on its own thread."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        cls: type[M] | None,
        handler: Callable[[Any], None],
        *,
        mode: str = "latest",
        capacity: int = 1024,
        history: bool | None = None,
    ):
        if mode not in ("latest", "reliable"):
            raise ValueError(f"subscription mode {mode!r}: expected latest or reliable")
        if capacity < 1:
            raise ValueError(f"subscription capacity {capacity} must be at least 1")
        self.key, self.cls, self.mode = key, cls, mode
        self.capacity = 1 if mode == "latest" else capacity
        self.stats = SubscriptionStats()
        self._encoding = cls.encoding() if cls is not None else None
        self._handler = handler
        self._last_warning = 0.0
        self._throttle = _LogThrottle(log)
        self._worker = _Worker(f"sub:{key}", self._deliver, self.capacity, overwrite=mode == "latest")
        self._misses: Any = None
        self.history = mode == "reliable" if history is None else history
        if not self.history:
            self._sub: Any = session.declare_subscriber(key, self._on_sample)
        else:
            # Late joiners get what AdvancedPublishers (history=N) still cache; samples seen missing
            # from them are asked for again; what cannot be recovered is counted in stats.missed.
            self._sub = zext.declare_advanced_subscriber(
                session, key, self._on_sample,
                history=zext.HistoryConfig(detect_late_publishers=True),
                recovery=zext.RecoveryConfig(periodic_queries=timedelta(seconds=RECOVERY_PERIOD_S), heartbeat=None),
            )
            self._misses = self._sub.sample_miss_listener(self._on_miss)

    # Runs on a Zenoh thread: only queue, never block.
    def _on_sample(self, sample: zenoh.Sample) -> None:
        self.stats.received += 1
        outcome = self._worker.offer((time.time_ns(), sample))
        if outcome == "overwrote":
            self.stats.overwritten += 1
        elif outcome == "full":
            self.stats.dropped += 1

    def _on_miss(self, miss: Any) -> None:
        self.stats.missed += miss.nb
        self._throttle("miss", logging.WARNING, "%s: missed %d sample(s) from a publisher (%d so far)", self.key, miss.nb, self.stats.missed)

    def _deliver(self, item: tuple[int, zenoh.Sample]) -> None:
        recv_ns, sample = item
        key = str(sample.key_expr)
        if sample.kind != zenoh.SampleKind.PUT:
            return
        try:
            payload = sample.payload.to_bytes()
            if self.cls is None:
                item: Any = RawSample(key, payload, str(sample.encoding), recv_ns)
            else:
                got = str(sample.encoding)
                if got != self._encoding:
                    raise DecodeError(f"encoding {got!r}, expected {self._encoding!r}", key=key, schema=self.cls.SCHEMA)
                item = decode(payload, self.cls, key=key)
        except DecodeError as e:
            self.stats.malformed += 1
            self._warn(f"dropped a malformed message: {e}")
            return
        try:
            self._handler(item)
            self.stats.delivered += 1
        except Exception as e:  # noqa: BLE001 - a handler bug must not kill the subscription
            self.stats.handler_errors += 1
            # Bad input (ValueError, LookupError: an action after the episode's end, say) is one
            # line; anything else shows its traceback the first time. Either way rate-limited.
            expected = isinstance(e, (ValueError, LookupError))
            self._throttle(type(e).__name__, logging.WARNING if expected else logging.ERROR,
                           "handler for %s failed: %s: %s (%d handler errors so far)", key, type(e).__name__, e,
                           self.stats.handler_errors, exc_info=not expected)

    def _warn(self, text: str) -> None:
        now = time.monotonic()
        if now - self._last_warning > 5.0:
            self._last_warning = now
            log.warning("%s (%d malformed so far on %s)", text, self.stats.malformed, self.key)

    def pending(self) -> int:
        return self._worker.pending()

    def drain(self, timeout: float = 5.0) -> bool:
        """Wait until every queued sample was handled; False if ``timeout`` passed first."""
        deadline = time.monotonic() + timeout
        while self.pending() or self._busy():
            if time.monotonic() > deadline:
                return False
            time.sleep(0.005)
        return True

    def _busy(self) -> bool:
        s = self.stats
        return s.received - s.overwritten - s.dropped > s.delivered + s.malformed + s.handler_errors

    def close(self) -> None:
        for obj in (self._misses, self._sub):
            try:
                if obj is not None:
                    obj.undeclare()
            except Exception:  # noqa: BLE001 - already gone with its session
                pass
        self._worker.close()


class Served:
    """A procedure served over a queryable; handled on a thread of ours, one call at a time.

    With ``once`` (procedures that change state: step, reset) a request runs at most once: its id
    (the query's attachment, set by :meth:`Bus.call`) and reply are kept, and a repeat of the
    id (a query Zenoh or the caller sent again after the link was lost) gets the first reply.
    """

    def __init__(self, session: zenoh.Session, key: str, req_cls: type[Message], handler: Callable[[Any], Message], once: bool = False):
        self.key, self.calls, self.errors, self.repeats = key, 0, 0, 0
        self.once = once
        self._req_cls, self._handler = req_cls, handler
        self._done: collections.OrderedDict[bytes, tuple[bool, bytes, str]] = collections.OrderedDict()
        self._throttle = _LogThrottle(log)
        self._worker = _Worker(f"rpc:{key}", self._answer)
        self._queryable = session.declare_queryable(key, self._worker.offer)

    def _answer(self, query: zenoh.Query) -> None:
        try:
            rid = query.attachment.to_bytes() if self.once and query.attachment is not None else None
            if rid is not None and rid in self._done:
                self.repeats += 1
                self._throttle("repeat", logging.INFO, "%s: request %s came again: answered with its first reply, not run again", self.key, rid.decode(errors="replace"))
                result = self._done[rid]
            else:
                result = self._run(query)
                if rid is not None:
                    self._done[rid] = result
                    while len(self._done) > ONCE_MEMORY:
                        self._done.popitem(last=False)
            ok, payload, encoding = result
            try:
                if ok:
                    query.reply(self.key, payload, encoding=zenoh.Encoding(encoding))
                else:
                    query.reply_err(payload, encoding=zenoh.Encoding(encoding))
            except Exception as e:  # noqa: BLE001 - the caller is gone (its link was lost): it may ask again
                self._throttle("reply", logging.WARNING, "%s: could not send the reply: %s", self.key, e)
        finally:
            query.drop()

    def _run(self, query: zenoh.Query) -> tuple[bool, bytes, str]:
        self.calls += 1
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            request = decode(payload, self._req_cls, key=self.key)
            reply = self._handler(request)
            return True, encode(reply), reply.encoding()
        except Exception as e:  # noqa: BLE001 - every failure goes back to the caller
            self.errors += 1
            if not isinstance(e, (ValueError, LookupError)):  # bad requests are the caller's to report
                self._throttle(type(e).__name__, logging.ERROR, "procedure %s failed: %s: %s", self.key, type(e).__name__, e, exc_info=True)
            return False, encode(RpcError(kind=type(e).__name__, text=str(e))), RpcError.encoding()

    def close(self) -> None:
        try:
            self._queryable.undeclare()
        except Exception:  # noqa: BLE001 - already gone with its session
            pass
        self._worker.close()


# --------------------------------------------------------------------------- the bus


@dataclass
class Bus:
    """One Zenoh session and everything declared on it; use as a context manager."""

    config: BusConfig = field(default_factory=BusConfig.from_env)
    session: zenoh.Session | None = None
    _owned: list[Any] = field(default_factory=list)
    _queriers: dict[str, Any] = field(default_factory=dict)
    _client_id: str = field(default_factory=lambda: uuid.uuid4().hex[:16])
    _calls: int = 0
    _calls_lock: threading.Lock = field(default_factory=threading.Lock)

    def __enter__(self) -> "Bus":
        self.open()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def open(self) -> "Bus":
        if self.session is None:
            try:
                self.session = zenoh.open(self.config.zenoh_config())
            except Exception as e:  # noqa: BLE001 - zenoh raises plain exceptions
                text = str(e).split("  at ")[0].strip()  # drop the Rust source location
                c = self.config
                if c.mode == "client" and "connect" in text.lower():
                    where = ", ".join(c.connect) or f"tcp/127.0.0.1:{c.port}"
                    raise BusOpenError(f"no Zenoh router answers at {where} (client mode needs a running zenohd 1.10.x there; "
                                       f"start one, or leave out --mode client to use peer mode): {text}") from None
                raise BusOpenError(f"could not open a Zenoh session (mode {c.mode}, connect {list(c.connect)}, "
                                   f"listen {list(c.listen)}, config {c.config_file}): {text}") from None
        return self

    @property
    def _s(self) -> zenoh.Session:
        if self.session is None:
            raise BusError("the bus is not open")
        return self.session

    def publisher(self, key: str, cls: type[M] | None = None, *, reliable: bool = False, block: bool | None = None, history: int = 0) -> Publisher[M]:
        """A publisher on ``key``.

        * ``reliable``: Zenoh's reliable channel, not express (otherwise best effort, express).
        * ``block``: wait when a subscriber's link is congested (a frozen subscriber then holds
          the publisher up, for up to 5 s); otherwise the sample is dropped for that subscriber
          only. Default: ``reliable``. Control loops (the sim) pass ``block=False``.
        * ``history``: keep the last ``history`` samples for late-joining and recovering
          subscribers (a ``zenoh.ext`` AdvancedPublisher with sample-miss detection), for
          one-off and low-rate streams (episode events, states, iteration reports).
        """
        if history < 0:
            raise ValueError(f"history {history} must not be negative")
        block = reliable if block is None else block
        qos = dict(
            encoding=zenoh.Encoding(cls.encoding()) if cls else None,
            congestion_control=zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP,
            reliability=zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT,
            express=not reliable,
        )
        if history:
            zpub: Any = zext.declare_advanced_publisher(
                self._s, key, **qos,
                cache=zext.CacheConfig(history, replies_config=zext.RepliesConfig(congestion_control=zenoh.CongestionControl.DROP)),
                sample_miss_detection=zext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=None),
                publisher_detection=True,
            )
            pub: Publisher[M] = Publisher(zpub, key, cls, matcher=self._s.declare_publisher(key), peers=self._peer_ids)
        else:
            pub = Publisher(self._s.declare_publisher(key, **qos), key, cls, peers=self._peer_ids)
        self._owned.append(pub)
        return pub

    def _peer_ids(self) -> set[str]:
        return {str(z) for z in self._s.info.peers_zid()} | {str(z) for z in self._s.info.routers_zid()}

    def subscribe(
        self,
        key: str,
        cls: type[M] | None,
        handler: Callable[[Any], None],
        *,
        mode: str = "latest",
        capacity: int = 1024,
        history: bool | None = None,
    ) -> Subscription[M]:
        """Subscribe to ``key``; ``cls`` None hands :class:`RawSample` s to ``handler`` undecoded.

        ``history`` (default: on in ``reliable`` mode) first hands over what publishers with a
        history still hold (samples from before this subscription), then recovers missed ones;
        off, only what is published from now on (a recording of a time window, say)."""
        sub: Subscription[M] = Subscription(self._s, key, cls, handler, mode=mode, capacity=capacity, history=history)
        self._owned.append(sub)
        return sub

    def serve(self, key: str, req_cls: type[Message], handler: Callable[[Any], Message], *, once: bool = False) -> Served:
        """Serve a procedure; ``once`` for those that change state (run at most once per request)."""
        served = Served(self._s, key, req_cls, handler, once=once)
        self._owned.append(served)
        return served

    def call(self, key: str, request: Message, reply_cls: type[M], *, timeout: float = 10.0) -> M:
        """Call the procedure at ``key``; raises :class:`RpcTimeout` (absent or slow service, named)
        or :class:`RemoteError` (the procedure raised).

        The call first waits (until ``timeout``) for a service to appear, then sends the request
        once, with a request id. Only if the query ends with no reply at all (the link to the
        service was lost: it was stopped for longer than Zenoh's lease, say) is the same request
        id asked again once the service is back; a ``once`` procedure answers that from memory.
        """
        payload, encoding = encode(request), zenoh.Encoding(request.encoding())
        with self._calls_lock:
            self._calls += 1
            rid = f"{self._client_id}-{self._calls}".encode()
        service, deadline = service_of(key), time.monotonic() + timeout
        sent = False
        while True:
            if not self._wait_for_service(key, deadline):
                lost = " (the link to it was lost during the call)" if sent else ""
                raise RpcTimeout(key, service, timeout, absent=not sent, detail=lost)
            left = max(deadline - time.monotonic(), 0.01)
            replies = self._s.get(key, payload=payload, encoding=encoding, attachment=rid, timeout=left, target=zenoh.QueryTarget.BEST_MATCHING)
            sent = True
            for reply in replies:
                if reply.ok is not None:
                    return decode(reply.ok.payload.to_bytes(), reply_cls, key=key)
                err = reply.err
                if str(err.encoding) != RpcError.encoding():  # Zenoh's own error: "Timeout"
                    text = err.payload.to_string()
                    if text.strip().lower() == "timeout":
                        raise RpcTimeout(key, service, timeout, absent=False)
                    raise RemoteError(key, "ZenohError", text)
                try:
                    e = decode(err.payload.to_bytes(), RpcError, key=key)
                except DecodeError:
                    raise RemoteError(key, "Error", err.payload.to_string()) from None
                raise RemoteError(key, e.kind, e.text)
            if time.monotonic() + 0.05 >= deadline:
                raise RpcTimeout(key, service, timeout, absent=False, detail=" (the query ended with no reply)")
            time.sleep(0.05)

    def _wait_for_service(self, key: str, deadline: float) -> bool:
        """Whether a queryable for ``key`` is known (waiting for one until ``deadline``)."""
        querier = self._queriers.get(key)
        if querier is None:
            querier = self._queriers[key] = self._s.declare_querier(key, target=zenoh.QueryTarget.BEST_MATCHING)
            self._owned.append(querier)
        while True:
            status = querier.matching_status
            if bool(getattr(status, "matching", status)):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)

    # -- liveliness ------------------------------------------------------------

    def declare_alive(self, rig: str, service: str, instance: str) -> zenoh.LivelinessToken:
        token = self._s.liveliness().declare_token(keys.alive(rig, service, instance))
        self._owned.append(token)
        return token

    def alive(self, rig: str | None = None, timeout: float = 1.0) -> list[keys.AliveToken]:
        """The live services, from their liveliness tokens."""
        found = []
        for reply in self._s.liveliness().get(keys.alive_pattern(rig), timeout=timeout):
            if reply.ok is not None:
                try:
                    found.append(keys.AliveToken.parse(str(reply.ok.key_expr)))
                except ValueError:
                    continue
        return sorted(set(found), key=lambda t: (t.rig, t.service, t.instance))

    def close(self) -> None:
        for obj in reversed(self._owned):
            try:
                obj.close() if hasattr(obj, "close") else obj.undeclare()
            except Exception:  # noqa: BLE001 - closing must go on
                log.debug("closing %r failed", obj, exc_info=True)
        self._owned.clear()
        self._queriers.clear()
        if self.session is not None:
            self.session.close()
            self.session = None

