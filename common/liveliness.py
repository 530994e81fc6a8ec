"""Which services are up, from their liveliness tokens (``veg/<rig>/@alive/<service>/<instance>``).

A process declares its token once its procedures and streams are declared
(:meth:`common.service.ServiceRuntime.ready`); it goes as soon as the process's connections
close. :class:`LivelinessMixin` is part of :class:`common.bus.Bus`: ``declare_alive``,
``alive`` (one query), ``watch_alive`` (a subscription) and ``wait_alive`` (until the named
services are up: the one way to wait for peers, instead of a fixed sleep).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

import zenoh

from common import keys
from common.errors import Stopped


class ServicesAbsent(RuntimeError):
    """The services waited for did not all come up in time (or a launcher said one failed)."""


def watch_alive(bus: Any, on_change: Callable[[keys.AliveToken, bool], None], rig: str | None = None) -> Any:
    """Call ``on_change(token, alive)`` for every liveliness token of ``rig`` (or of all rigs):
    True for those already there and each that appears, False for each that goes (a process that
    dies loses its token as soon as its connections close). ``on_change`` runs on a Zenoh thread:
    it must not block. Returns the subscriber (``undeclare()`` it, or leave it to the session)."""

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            token = keys.AliveToken.parse(str(sample.key_expr))
        except ValueError:
            return
        on_change(token, sample.kind == zenoh.SampleKind.PUT)

    if bus.session is None:
        raise RuntimeError("watch_alive: the bus is not open")
    return bus.session.liveliness().declare_subscriber(keys.alive_pattern(rig), on_sample, history=True)


class LivelinessMixin:
    """The liveliness half of :class:`common.bus.Bus`."""

    _s: zenoh.Session
    _owned: list[Any]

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

    def watch_alive(self, on_change: Callable[[keys.AliveToken, bool], None], rig: str | None = None) -> Any:
        return watch_alive(self, on_change, rig)

    def wait_alive(self, services: Iterable[tuple[str, str]], timeout: float, *, stop: threading.Event | None = None,
                   failed: Callable[[], str | None] = lambda: None, what: str = "") -> None:
        """Until every ``(rig, service)`` holds a liveliness token. Raises :class:`ServicesAbsent`
        naming the missing ones after ``timeout``, or at once when ``failed()`` names a failure (a
        launcher's child that gave up); ``stop`` set (Ctrl-C) raises :class:`~common.errors.Stopped`."""
        want = set(services)
        up: dict[tuple[str, str], set[str]] = {w: set() for w in want}
        changed = threading.Condition()

        def on_change(token: keys.AliveToken, alive: bool) -> None:
            k = (token.rig, token.service)
            if k in up:
                with changed:
                    (up[k].add if alive else up[k].discard)(token.instance)
                    changed.notify_all()

        sub = self.watch_alive(on_change)
        deadline = time.monotonic() + timeout
        try:
            with changed:
                while True:
                    missing = sorted(k for k, v in up.items() if not v)
                    if not missing:
                        return
                    why = failed()
                    if why:
                        raise ServicesAbsent(why)
                    if stop is not None and stop.is_set():
                        raise Stopped(f"stopped while waiting for {', '.join(f'{s}@{r}' for r, s in missing)}")
                    left = deadline - time.monotonic()
                    if left <= 0:
                        names = ", ".join(f"{s}@{r}" for r, s in missing)
                        raise ServicesAbsent(f"{names} did not come up within {timeout:g} s{what}")
                    changed.wait(min(left, 0.1))
        finally:
            sub.undeclare()
