"""Two small pieces the bus's subscriptions and procedures share: a worker thread fed without
blocking, and a rate-limited log."""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from typing import Any


class LogThrottle:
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


def next_item(cond: threading.Condition, queue: collections.deque, closed: Callable[[], bool]) -> Any:
    """With ``cond`` held: the oldest item of ``queue``, waiting for one; None once ``closed()`` and
    the queue is empty (what was queued before closing is still handed over). Items are never None."""
    while not queue and not closed():
        cond.wait()
    return queue.popleft() if queue else None


class Worker:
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
                item = next_item(self._cond, self._queue, lambda: self._closed)
            if item is None:
                return
            self._handle(item)

    def close(self) -> None:
        """Hand over what is queued, then stop."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=10.0)
