"""The perception pipeline every frame -> message service shares (objects, hands, descriptors), free of Zenoh.

A :class:`Perception` takes the camera's RGB-D frames as raw samples and, on one worker thread,
turns the newest into a message with :meth:`Perception.process` (what a service's ``service.py``
defines), published with the SOURCE frame's header (stamp, seq, frame_id), so a consumer can
pair results with frames::

    on a bus thread      offer(sample): replica filter by header seq, keep the newest only
    on the worker        decode -> process(frame) -> publish(msg)

* **Latest only.** A slow detector never queues frames: a frame still waiting when a newer one
  comes is replaced (``overwritten``).
* **Replicas.** Several processes may share one stream: replica ``i`` of ``n`` takes the frames
  whose header ``seq % n == i`` (read before decoding, :func:`common.recording.header.read_seq`),
  so each frame is processed once with no coordination; the others are ``skipped`` at once.
  ``i`` and ``n`` are given (flags, ``veg up``'s numbering) or, by membership, follow the live
  replicas' liveliness tokens (:meth:`Perception.set_membership`: ``docker compose --scale``);
  while one joins or leaves, a frame may be taken by two replicas or by none, for as long as the
  token takes to reach the others (milliseconds on one host).
* **Bad input.** A payload that is not an RGB-D frame is counted (``malformed``) and dropped; a
  frame ``process`` raises on is counted (``errors``) and dropped; either way the service goes on,
  with one log line per kind of failure, rate-limited.

The wiring is one call, :meth:`common.service.ServiceRuntime.perceive`.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from common.messages import DecodeError, Message, RGBDFrame, decode
from common.recording.header import read_seq
from common.samples import RawSample
from common.workers import LogThrottle


def replica_of(replica: int, replicas: int | None, env: Mapping[str, str] = os.environ) -> tuple[int, int]:
    """``(replica, replicas)`` of this process: the flags where given (``replica`` -1 and
    ``replicas`` None mean not given), else ``VEG_REPLICA`` / ``VEG_REPLICAS`` (set by
    ``veg up objects objects``), else 0 of 1. ValueError naming the value that does not fit."""
    try:
        r = replica if replica >= 0 else int(env.get("VEG_REPLICA", "0"))
        n = replicas if replicas is not None else int(env.get("VEG_REPLICAS", "1"))
    except ValueError as e:
        raise ValueError(f"VEG_REPLICA / VEG_REPLICAS: not a whole number ({e})") from None
    if n < 1 or not 0 <= r < n:
        raise ValueError(f"replica {r} of {n}: expected 0 <= replica < replicas")
    return r, n


@dataclass
class PerceptionStats:
    received: int = 0  # samples offered
    skipped: int = 0  # frames of other replicas
    overwritten: int = 0  # replaced by a newer frame before the worker took them
    malformed: int = 0  # not a veg RGB-D frame: dropped
    errors: int = 0  # frames process() raised on: dropped
    published: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class Perception:
    """Frames in, one :attr:`output` message per processed frame out. A subclass names its
    :attr:`output` and either defines :meth:`process` or is given a ``node`` whose ``process(frame)``
    it calls (and whose ``stats.as_dict()``, if it has one, is logged with the pipeline's)."""

    output: type[Message] = Message

    def __init__(self, node: Any = None, *, replica: int = 0, replicas: int = 1, log: logging.Logger | None = None):
        self.node = node
        if replicas < 1 or not 0 <= replica < replicas:
            raise ValueError(f"replica {replica} of {replicas}: expected 0 <= replica < replicas")
        self.replica, self.replicas = replica, replicas
        self.counts = PerceptionStats()
        # ObjectsService logs as veg.objects, like the service's runtime
        self.log = log or logging.getLogger("veg." + type(self).__name__.removesuffix("Service").lower())
        self._throttle = LogThrottle(self.log)
        self._cond = threading.Condition()
        self._waiting: RawSample | None = None

    def process(self, frame: RGBDFrame) -> Message:
        """One frame -> its message (the frame's header is put on it when published); raising
        drops the frame (counted)."""
        if self.node is None:
            raise NotImplementedError(f"{type(self).__name__}: no node to process frames and no process() of its own")
        return self.node.process(frame)

    def extra_stats(self) -> dict[str, Any]:
        """The service's own figures, logged with the pipeline's: the node's ``stats.as_dict()``."""
        stats = getattr(self.node, "stats", None)
        return stats.as_dict() if hasattr(stats, "as_dict") else {}

    def stats(self) -> dict[str, Any]:
        return {**self.counts.as_dict(), **self.extra_stats()}

    def mine(self, seq: int) -> bool:
        """Whether this replica takes the frame numbered ``seq``."""
        replica, replicas = self.replica, self.replicas  # one pair: set_membership may swap it from another thread
        return seq % replicas == replica

    def set_membership(self, instances: list[str], me: str) -> tuple[int, int] | None:
        """Replicas by membership: this process is ``me`` among the live ``instances`` of its service on
        its rig (their liveliness tokens); the k-th of n in sorted order takes ``seq % n == k``. None (no
        change) while ``me`` is not among them yet: until then it takes every frame."""
        live = sorted(set(instances))
        if me not in live:
            return None
        pair = (live.index(me), len(live))
        if pair == (self.replica, self.replicas):
            return None
        self.replica, self.replicas = pair
        return pair

    # ---------------------------------------------------------------- a bus thread: never blocks

    def offer(self, sample: RawSample) -> None:
        """Hand a received sample over (a cheap header read; frames of other replicas go at once)."""
        self.counts.received += 1
        seq = read_seq(sample.payload)
        if seq is None:
            self._malformed(sample.key, "no veg header")
            return
        if not self.mine(seq):
            self.counts.skipped += 1
            return
        with self._cond:
            if self._waiting is not None:
                self.counts.overwritten += 1
            self._waiting = sample
            self._cond.notify()

    # ---------------------------------------------------------------- the worker

    def step(self, publish: Callable[[Message], None], timeout: float = 0.0) -> bool:
        """Process the newest waiting frame, waiting up to ``timeout`` s for one; False if none came."""
        with self._cond:
            if self._waiting is None:
                self._cond.wait(timeout)
            sample, self._waiting = self._waiting, None
        if sample is None:
            return False
        if sample.encoding != RGBDFrame.encoding():
            self._malformed(sample.key, f"encoding {sample.encoding!r}, expected {RGBDFrame.encoding()!r}")
            return True
        try:
            frame = decode(sample.payload, RGBDFrame, key=sample.key)
        except DecodeError as e:
            self._malformed(sample.key, str(e))
            return True
        try:
            msg = self.process(frame)
        except Exception as e:  # noqa: BLE001 - one bad frame must not stop the service
            self.counts.errors += 1
            expected = isinstance(e, (ValueError, LookupError))  # bad input: one line; a bug: its traceback once
            self._throttle(type(e).__name__, logging.WARNING if expected else logging.ERROR,
                           "dropped frame seq %d: %s: %s (%d errors so far)", frame.header.seq, type(e).__name__, e,
                           self.counts.errors, exc_info=not expected)
            return True
        h = frame.header
        msg.header.stamp_ns, msg.header.seq, msg.header.frame_id = h.stamp_ns, h.seq, h.frame_id
        publish(msg)
        self.counts.published += 1
        return True

    def run(self, publish: Callable[[Message], None], stop: threading.Event) -> None:
        """:meth:`step` until ``stop`` is set."""
        while not stop.is_set():
            self.step(publish, timeout=0.2)

    def _malformed(self, key: str, why: str) -> None:
        with self._cond:  # counted from the bus thread (no header) and from the worker (cannot decode)
            self.counts.malformed += 1
        self._throttle("malformed", logging.WARNING, "%s: dropped a malformed frame: %s (%d malformed so far)",
                       key, why, self.counts.malformed)
