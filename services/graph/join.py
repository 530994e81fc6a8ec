"""Joining one step's inputs, free of Zenoh: the robot state and each perception stream of a step.

The simulator publishes, after every reset and step and before it replies, the robot state and
one frame per camera with the same stamp; each perception service publishes its result with the
SOURCE frame's header (stamp, seq, frame_id). So a step's pieces share the stamp; the perception
streams of one frame share (camera, seq) as well, which is checked (a result carrying another
seq for the same stamp is a mismatch: counted and dropped).

A step is complete once its robot state and every required stream are in. A step whose robot
state has waited ``timeout_s`` without some stream is handed out incomplete, naming what is
missing (the caller marks it invalid and says so). Pieces whose robot state never comes are
dropped after ``4 * timeout_s`` (``orphans``). Steps come out in stamp order, each once.

Episodes: the robot state at ``t == 0`` is a reset; its stamp names the episode (the
controller reads the same stamp from the reset's reply), so a step is matched by (episode, t).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class Step:
    stamp: int
    robot: Any = None  # common.messages.RobotState
    episode: int | None = None
    streams: dict[str, Any] = field(default_factory=dict)
    frame: tuple[str, int] | None = None  # (camera, seq) of the source frame
    first_s: float = 0.0  # when the first piece arrived (monotonic s)
    robot_s: float = 0.0  # when the robot state arrived
    last_s: float = 0.0  # when the last piece arrived
    missing: list[str] = field(default_factory=list)  # required streams absent when handed out

    @property
    def wait_ms(self) -> float:
        """From the robot state to the step's last piece (the perception's lag behind the simulator)."""
        return 1000.0 * max(0.0, self.last_s - self.robot_s) if self.robot is not None else 0.0


@dataclass
class JoinStats:
    complete: int = 0
    incomplete: int = 0
    orphans: int = 0
    mismatched: int = 0
    late: int = 0  # a piece for a step already handed out

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class StepJoiner:
    def __init__(self, streams: tuple[str, ...], timeout_s: float, keep_done: int = 1024) -> None:
        if not timeout_s > 0:
            raise ValueError(f"timeout_s {timeout_s}: must be positive")
        self.streams, self.timeout_s = tuple(streams), float(timeout_s)
        self.pending: dict[int, Step] = {}
        self.stats = JoinStats()
        self.episode: int | None = None
        self._done: dict[int, None] = {}  # stamps handed out (bounded), to count late pieces
        self._keep_done = keep_done

    def _step(self, stamp: int, now: float) -> Step | None:
        if stamp in self._done:
            self.stats.late += 1
            return None
        s = self.pending.get(stamp)
        if s is None:
            s = self.pending[stamp] = Step(stamp, first_s=now)
        s.last_s = now
        return s

    def add_robot(self, msg: Any, now: float) -> None:
        if msg.t == 0:
            self.episode = msg.header.stamp_ns
        s = self._step(msg.header.stamp_ns, now)
        if s is None:
            return
        s.robot, s.robot_s, s.episode = msg, now, self.episode

    def add(self, name: str, msg: Any, now: float) -> None:
        if name not in self.streams:
            raise ValueError(f"stream {name!r} is not one of {self.streams}")
        frame = (getattr(msg, "camera", "") or msg.header.frame_id, msg.header.seq)
        s = self.pending.get(msg.header.stamp_ns)
        if s is not None and s.frame is not None and s.frame != frame:
            self.stats.mismatched += 1
            return
        s = self._step(msg.header.stamp_ns, now)
        if s is None:
            return
        s.frame = frame
        s.streams[name] = msg

    def pop(self, now: float) -> list[Step]:
        """The steps ready to hand out, in stamp order: complete ones, and those whose robot state
        waited ``timeout_s`` (their ``missing`` filled in). A step waits behind an older one still pending."""
        out: list[Step] = []
        for stamp in sorted(self.pending):
            s = self.pending[stamp]
            if s.robot is None:
                if now - s.first_s > 4 * self.timeout_s:
                    self.stats.orphans += 1
                    self._finish(stamp)
                continue
            missing = [n for n in self.streams if n not in s.streams]
            if missing and now - s.robot_s <= self.timeout_s:
                break  # keep the order: later steps wait for this one
            s.missing = missing
            if missing:
                self.stats.incomplete += 1
                s.last_s = now
            else:
                self.stats.complete += 1
            out.append(s)
            self._finish(stamp)
        return out

    def _finish(self, stamp: int) -> None:
        self.pending.pop(stamp, None)
        self._done[stamp] = None
        while len(self._done) > self._keep_done:
            self._done.pop(next(iter(self._done)))
