"""What happened to a run, for its ``summary.json`` (``faults``): every invalid step, redone
rollout or mean execution, and every service of a worker's chain that went away or came back, in
order, with the iteration it fell in. Written from any thread."""

from __future__ import annotations

import threading
import time

KINDS = ("rollout_redone", "mean_execution_redone", "service_lost", "service_back")


class FaultLog:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._t0 = time.monotonic()
        self.iteration = 0  # the loop sets it: the iteration faults fall in (0: the initial policy's mean execution)
        self._rows: list[dict] = []

    def add(self, kind: str, rig: str, why: str = "", **more: object) -> None:
        if kind not in KINDS:
            raise ValueError(f"fault kind {kind!r}: expected one of {', '.join(KINDS)}")
        with self._lock:
            self._rows.append({"t_s": round(time.monotonic() - self._t0, 2), "iteration": self.iteration, "kind": kind, "rig": rig,
                               "why": why, **more})

    def rows(self) -> list[dict]:
        with self._lock:
            return [dict(r) for r in self._rows]

    def counts(self) -> dict[str, int]:
        with self._lock:
            return {k: n for k in KINDS if (n := sum(r["kind"] == k for r in self._rows))}
