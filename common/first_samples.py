"""Samples lost before the first one a subscription received from a publisher, fetched back.

A ``zenoh.ext`` AdvancedSubscriber takes the first sample it gets from a publisher as that
publisher's start: a sample lost on the way before it (a droppable put that the transport
dropped under congestion, say) is neither recovered nor counted as missed, and a history reply
that brings it later is discarded as old. An AdvancedPublisher numbers its samples from 0
(``source_info.source_sn``) and keeps its last N in a cache, so a subscription that was up
before its publishers started (``from_start``: ``veg demo record``'s recorder) knows that a first
sample numbered k > 0 means 0 .. k-1 went missing, and asks that publisher's cache for them
before it hands the first sample on. What the cache no longer holds stays missing, for the
caller's own checks (sequence gaps, published counts) to report.

This module holds the bookkeeping, free of Zenoh (:class:`FirstFetch`, :class:`NewSources`);
:class:`common.bus.Subscription` sends the queries.
"""

from __future__ import annotations

import threading
from typing import Any, Hashable

MAX_ATTEMPTS = 3  # queries per publisher: a reply of a droppable cache can be dropped too
RETRY_PAUSES_S = (0.05, 0.2)  # before the 2nd and the 3rd query


class NewSources:
    """Which publishers (``source_id``) a subscription has had a sample from; thread-safe."""

    def __init__(self) -> None:
        self._seen: set[Hashable] = set()
        self._lock = threading.Lock()

    def lost_before(self, source: Hashable, sn: int) -> bool:
        """Count a sample numbered ``sn`` from ``source``: True when it is the first from that
        source and not its publisher's first (``sn`` > 0), i.e. samples 0 .. sn-1 are due first."""
        with self._lock:
            if source in self._seen:
                return False
            self._seen.add(source)
        return sn > 0


class FirstFetch:
    """The samples 0 .. ``first_sn``-1 of one publisher, asked of its cache while the subscription
    holds back its first received sample (numbered ``first_sn``). Replies come in on Zenoh's
    threads (:meth:`add`, :meth:`done`); the subscription's own thread waits (:meth:`wait`),
    asks again for what is still missing (:meth:`wanted`, up to :data:`MAX_ATTEMPTS` queries) and
    then takes the samples in order (:meth:`take`), after which late replies are ignored."""

    def __init__(self, key: str, source: Hashable, first_sn: int):
        if first_sn < 1:
            raise ValueError(f"first_sn {first_sn}: nothing is missing before sample 0")
        self.key, self.source, self.first_sn = key, source, first_sn
        self.attempts = 0
        self._got: dict[int, tuple[int, Any]] = {}  # sn -> (receive time ns, sample)
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._taken = False

    def missing(self) -> list[int]:
        with self._lock:
            return [sn for sn in range(self.first_sn) if sn not in self._got]

    def wanted(self) -> str | None:
        """The next query's ``_sn`` range (zenoh.ext's cache parameter, both ends included) and
        counts it as sent; None when nothing is missing or the attempts are used up."""
        missing = self.missing()
        if not missing or self.attempts >= MAX_ATTEMPTS:
            return None
        self.attempts += 1
        self._done.clear()
        return f"{missing[0]}..{missing[-1]}"

    def add(self, sn: int, sample: Any, recv_ns: int) -> bool:
        """A reply: kept if it is one of the missing; False if not (a duplicate, not below the
        first sample, or come after :meth:`take`)."""
        with self._lock:
            if self._taken or not 0 <= sn < self.first_sn or sn in self._got:
                return False
            self._got[sn] = (recv_ns, sample)
            return True

    def done(self) -> None:
        """The current query is over (its last reply came, or it timed out)."""
        self._done.set()

    def wait(self, timeout: float) -> bool:
        return self._done.wait(timeout)

    def take(self) -> list[tuple[int, Any]]:
        """(receive time ns, sample) of what came, in sequence order; later replies are ignored."""
        with self._lock:
            self._taken = True
            return [self._got[sn] for sn in sorted(self._got)]
