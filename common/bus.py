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
  they join late and ask for samples they detect as missed. One that was up before its
  publishers (``from_start``) also fetches what was lost before a publisher's first received
  sample, which zenoh.ext neither recovers nor counts (:mod:`common.first_samples`).

Split along its seams: :mod:`common.bus_config` (joining the network), :mod:`common.rpc`
(procedures, calls, once-only), :mod:`common.liveliness` (who is up), :mod:`common.errors`;
this module keeps the session and publish/subscribe, and re-exports the rest, so
``from common.bus import Bus, BusConfig, RemoteError, RpcTimeout`` keeps working.
"""

from __future__ import annotations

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

from common.bus_config import DEFAULT_PORT, MODES, BusConfig  # noqa: F401 - re-exported
from common.errors import BusError, BusOpenError, RemoteError, RpcTimeout, service_of  # noqa: F401 - re-exported
from common.liveliness import LivelinessMixin, ServicesAbsent, watch_alive  # noqa: F401 - re-exported
from common.codec import encode_reused
from common.first_samples import MAX_ATTEMPTS, RETRY_PAUSES_S, FirstFetch, NewSources
from common.messages import DecodeError, M, decode
from common.rpc import ONCE_MEMORY, RpcMixin, Served  # noqa: F401 - re-exported
from common.samples import RawSample  # noqa: F401 - re-exported
from common.workers import LogThrottle, Worker

log = logging.getLogger("veg.bus")

RECOVERY_PERIOD_S = 1.0  # how often a reliable subscription asks AdvancedPublishers for samples it missed
SETTLE_S = 0.1  # how long the set of peers must stay the same before a matched publisher sends
FIRST_QUERY_TIMEOUT_S = 1.0  # a from_start subscription's query for what a publisher sent before its first received sample

# --------------------------------------------------------------------------- publish / subscribe

@dataclass
class SubscriptionStats:
    received: int = 0
    delivered: int = 0
    malformed: int = 0
    overwritten: int = 0  # latest mode: older samples replaced before they were handled
    dropped: int = 0  # reliable mode: queue full
    handler_errors: int = 0
    missed: int = 0  # samples Zenoh saw missing from an AdvancedPublisher and could not recover
    fetched: int = 0  # from_start: samples lost before a publisher's first received one, fetched from its cache

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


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

    def publish(self, msg: M, *, keep_header: bool = False) -> None:
        """Publish ``msg`` numbered with this publisher's own count, or with ``keep_header`` as it is
        (a result that carries its source frame's header: stamp, seq, frame_id)."""
        if self.cls is not None and not isinstance(msg, self.cls):
            raise TypeError(f"publisher on {self.key} takes {self.cls.__name__}, got {type(msg).__name__}")
        if not keep_header:
            msg.header.seq = self.seq
        self.seq += 1
        # put copies the payload before it returns, so the codec's reused buffer can go straight in.
        self._pub.put(encode_reused(msg), encoding=self._encoding or zenoh.Encoding(msg.encoding()))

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
        from_start: bool = False,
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
        self._throttle = LogThrottle(log)
        self._worker = Worker(f"sub:{key}", self._deliver, self.capacity, overwrite=mode == "latest")
        self._misses: Any = None
        self.history = mode == "reliable" if history is None else history
        if from_start and not self.history:
            raise ValueError(f"subscription on {key}: from_start needs history (the publishers' caches)")
        self._session = session
        self._new_sources = NewSources() if from_start else None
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
        fetch = None
        if self._new_sources is not None and (si := sample.source_info) is not None:
            source = (str(si.source_id.zid), si.source_id.eid)
            if self._new_sources.lost_before(source, si.source_sn):
                # The publisher's samples 0 .. sn-1 went missing before this, its first here: ask its
                # cache now (before it drops them), hand them on before this one (see _deliver).
                fetch = FirstFetch(str(sample.key_expr), source, si.source_sn)
                self._query_first(fetch)
        self.stats.received += 1
        outcome = self._worker.offer((time.time_ns(), sample, fetch))
        if outcome == "overwrote":
            self.stats.overwritten += 1
        elif outcome == "full":
            self.stats.dropped += 1

    def _on_miss(self, miss: Any) -> None:
        self.stats.missed += miss.nb
        self._throttle("miss", logging.WARNING, "%s: missed %d sample(s) from a publisher (%d so far)", self.key, miss.nb, self.stats.missed)

    def _query_first(self, fetch: FirstFetch) -> bool:
        """Ask the publisher's cache (zenoh.ext's queryable ``<key>/@adv/pub/<zid>/<eid>/_``, its
        ``_sn`` range) for the samples ``fetch`` still lacks; False if there is nothing to ask."""
        sn_range = fetch.wanted()
        if sn_range is None:
            fetch.done()
            return False
        zid, eid = fetch.source

        def on_reply(reply: zenoh.Reply) -> None:
            s = reply.ok
            si = s.source_info if s is not None else None
            if si is not None and (str(si.source_id.zid), si.source_id.eid) == fetch.source:
                fetch.add(si.source_sn, s, time.time_ns())

        try:
            self._session.get(zenoh.Selector(f"{fetch.key}/@adv/pub/{zid}/{eid}/**", f"_sn={sn_range}"),
                              zenoh.handlers.Callback(on_reply, fetch.done),
                              consolidation=zenoh.ConsolidationMode.NONE,  # every sample, not the latest per key
                              accept_replies=zenoh.ReplyKeyExpr.ANY,  # replies come on the sample's key
                              timeout=FIRST_QUERY_TIMEOUT_S)
        except Exception as e:  # noqa: BLE001 - a closing session: the sample goes on without them
            log.debug("%s: query for the samples before the first failed: %s", fetch.key, e)
            fetch.done()
        return True

    def _fetch_first(self, fetch: FirstFetch, recv_ns: int) -> int:
        """Hand on what the publisher's cache had of the samples before the first received one (asking
        again for what did not come, up to MAX_ATTEMPTS queries); returns the first one's receive time,
        no earlier than theirs."""
        while True:
            fetch.wait(FIRST_QUERY_TIMEOUT_S + 1.0)  # the query ends by itself within its timeout
            if not fetch.missing() or fetch.attempts >= MAX_ATTEMPTS:
                break
            time.sleep(RETRY_PAUSES_S[fetch.attempts - 1])
            self._query_first(fetch)
        got = fetch.take()
        for t, s in got:
            self.stats.fetched += 1
            self._hand(t, s)
            recv_ns = max(recv_ns, t)
        lacking = len(fetch.missing())
        if got:
            log.info("%s: fetched %d sample(s) sent before the first received one from its publisher's cache", fetch.key, len(got))
        if lacking:
            log.warning("%s: %d sample(s) sent before the first received one are not in its publisher's cache any more", fetch.key, lacking)
        return recv_ns

    def _deliver(self, item: tuple[int, zenoh.Sample, FirstFetch | None]) -> None:
        recv_ns, sample, fetch = item
        if fetch is not None:
            recv_ns = self._fetch_first(fetch, recv_ns)
        self._hand(recv_ns, sample)

    def _hand(self, recv_ns: int, sample: zenoh.Sample) -> None:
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
        return s.received + s.fetched - s.overwritten - s.dropped > s.delivered + s.malformed + s.handler_errors

    def close(self) -> None:
        for obj in (self._misses, self._sub):
            try:
                if obj is not None:
                    obj.undeclare()
            except Exception:  # noqa: BLE001 - already gone with its session
                pass
        self._worker.close()


# --------------------------------------------------------------------------- the bus


@dataclass
class Bus(RpcMixin, LivelinessMixin):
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
            if os.environ.get("RUST_LOG"):  # Zenoh's own log (RUST_LOG=zenoh_transport=debug, say), to stderr
                zenoh.try_init_log_from_env()
            c = self.config
            if c.certs and not c.role:  # a command, not a service: a person's certificate
                import dataclasses

                from common.security import check_certs

                try:
                    check_certs(c.certs, "veg")
                except ValueError as e:
                    raise BusOpenError(str(e)) from None
                c = self.config = dataclasses.replace(c, role="veg")
            deadline, pause, attempt = time.monotonic() + (c.router_wait_s if c.mode == "client" else 0.0), 0.5, 0
            while True:
                attempt += 1
                try:
                    self.session = zenoh.open(c.zenoh_config())
                    break
                except Exception as e:  # noqa: BLE001 - zenoh raises plain exceptions
                    text = str(e).split("  at ")[0].strip()  # drop the Rust source location
                    where = ", ".join(c.connect) or f"tcp/127.0.0.1:{c.port}"
                    no_router = c.mode == "client" and "connect" in text.lower()
                    if no_router and time.monotonic() + pause < deadline:  # a router started after its clients: wait for it
                        log.warning("no Zenoh router answers at %s yet (attempt %d); trying again in %.1f s, for %.0f s more",
                                    where, attempt, pause, deadline - time.monotonic())
                        time.sleep(pause)
                        pause = min(2 * pause, 4.0)
                        continue
                    if no_router:
                        raise BusOpenError(f"no Zenoh router answers at {where} (tried {attempt} time(s) over {c.router_wait_s:g} s; "
                                           f"client mode needs a router there: `veg router --listen {where}`, or zenohd 1.10.x; "
                                           f"or leave out --mode client to use peer mode): {text}") from None
                    raise BusOpenError(f"could not open a Zenoh session (mode {c.mode}, connect {list(c.connect)}, "
                                       f"listen {list(c.listen)}, config {c.config_file}): {text}") from None
            if c.mode == "client":
                self._watch_router()
        return self

    def _watch_router(self) -> None:
        """Client mode: log when the link to the router is lost and when it is back."""
        def watch() -> None:
            up = True
            while self.session is not None:
                time.sleep(1.0)
                s = self.session
                try:
                    now = bool(list(s.info.routers_zid())) if s is not None else up
                except Exception:  # noqa: BLE001 - the session is closing
                    return
                if now != up:
                    up = now
                    if up:
                        log.warning("the link to the Zenoh router is back")
                    else:
                        log.warning("lost the link to the Zenoh router at %s: messages wait until it is back",
                                    ", ".join(self.config.connect) or f"tcp/127.0.0.1:{self.config.port}")

        threading.Thread(target=watch, name="router-watch", daemon=True).start()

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

    def wait_peers(self, timeout: float, settle: float = 2 * SETTLE_S) -> bool:
        """Until the session has found its peers: at least one, then no new one for ``settle`` s (in
        peer mode they are found one by one, by gossip). False if none came within ``timeout``."""
        deadline = time.monotonic() + timeout
        seen = self._peer_ids()
        while not seen:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
            seen = self._peer_ids()
        still_since = time.monotonic()
        while time.monotonic() - still_since < settle and time.monotonic() < deadline:
            time.sleep(0.01)
            now = self._peer_ids()
            if now != seen:
                seen, still_since = now, time.monotonic()
        return True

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
        from_start: bool = False,
    ) -> Subscription[M]:
        """Subscribe to ``key``; ``cls`` None hands :class:`RawSample` s to ``handler`` undecoded.

        ``history`` (default: on in ``reliable`` mode) first hands over what publishers with a
        history still hold (samples from before this subscription), then recovers missed ones;
        off, only what is published from now on (a recording of a time window, say).

        ``from_start`` (with history): the publishers start after this subscription, so each one's
        first sample is its number 0; a first received sample numbered k > 0 is held back until the
        samples 0 .. k-1 lost on the way are fetched from that publisher's cache (``veg demo record``)."""
        sub: Subscription[M] = Subscription(self._s, key, cls, handler, mode=mode, capacity=capacity, history=history, from_start=from_start)
        self._owned.append(sub)
        return sub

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
