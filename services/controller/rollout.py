"""The controller's side of the rollout loop, free of Zenoh: the simulator as a RolloutEnv.

:class:`GraphEnv` (the default, the graph cost): the state of each step is the graph service's
``GraphState`` (robot features + the graph part), awaited after each reset and step by
(episode, step). :class:`SimEnv` (the stand-in cost, for tests of the loop only): the robot's
own state, with :func:`stand_in_reference`, a plainly named stand-in target that says nothing
about imitation quality.

Within one imitation run every rollout starts from the same scene (one reset seed): the
time-varying linear-Gaussian policy is fitted to one initial-state distribution, as in
GPS's conditions. Runs differ by their seed (the paper's 6 cm start perturbation).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any, Protocol

import numpy as np

from common.errors import Stopped
from common.messages import ResetRequest, RobotState, StepRequest
from common.procedures import SIM
from common.tasks import get_task

from .errors import BadState, EnvLost

log = logging.getLogger("veg.controller")

# Layout of the robot-state vector (the graph service appends the graph's features after it).
from common.robot_features import EE, GRIPPER, JOINTS, ROBOT_DIM, TILT, YAW, robot_features  # noqa: E402,F401 - re-exported


def check_state(msg: RobotState, source: str) -> RobotState:
    """Raise :class:`BadState` naming ``source`` and the fields if ``msg`` holds NaN or inf."""
    bad = [name for name in ("joint_positions", "ee_position", "ee_quaternion", "ee_yaw", "ee_tilt", "gripper")
           if not np.all(np.isfinite(np.asarray(getattr(msg, name), float)))]
    if bad:
        raise BadState(f"{source} answered a non-finite state (t={msg.t}): {', '.join(f'{n}={getattr(msg, n)}' for n in bad)}")
    return msg


class SimClient(Protocol):
    """What the controller needs of one simulator worker (the wiring calls its RPCs)."""

    def reset(self, task: str, seed: int, variation: dict) -> RobotState: ...

    def step(self, u: np.ndarray) -> RobotState: ...


FIRST_SIGHT_S = 2.0  # how long a call waits for the first sight of a worker's token


class WorkerPresence:
    """Which simulator workers are up, fed from their liveliness tokens (``update``, from any
    thread). A worker is up while at least one of its instances holds a token; every time its
    last one goes, its ``losses`` count grows, which aborts the calls in flight to it."""

    def __init__(self, rigs: tuple[str, ...] | list[str]):
        self._instances: dict[str, set[str]] = {r: set() for r in rigs}
        self.losses: dict[str, int] = dict.fromkeys(rigs, 0)
        self._lock = threading.Lock()
        self.events: list[tuple[float, str, str, bool]] = []  # (wall time, rig, instance, up), for the log and the summary

    def update(self, rig: str, instance: str, alive: bool) -> None:
        with self._lock:
            if rig not in self._instances:
                return
            live = self._instances[rig]
            was = bool(live)
            (live.add if alive else live.discard)(instance)
            if was and not live:
                self.losses[rig] += 1
            if was != bool(live):
                self.events.append((time.time(), rig, instance, alive))
                if not alive:
                    log.warning("simulator worker %s lost (instance %s: its liveliness token went away)", rig, instance)
                elif self.losses[rig]:
                    log.warning("simulator worker %s is back (instance %s)", rig, instance)

    def event_dicts(self) -> list[dict]:
        with self._lock:
            return [{"time": round(t, 3), "rig": r, "instance": i, "event": "up" if a else "lost"} for t, r, i, a in self.events]

    def up(self, rig: str) -> bool:
        with self._lock:
            return bool(self._instances.get(rig))

    def wait_up(self, rig: str, timeout: float) -> bool:
        """Whether ``rig`` is up, waiting up to ``timeout`` s for its token if it was never seen:
        the watch's history may arrive after the liveliness query that found the worker."""
        deadline = time.monotonic() + timeout
        while not self.up(rig):
            with self._lock:
                seen_before = any(r == rig for _, r, _, _ in self.events)
            if seen_before or time.monotonic() >= deadline:
                return False
            time.sleep(0.02)
        return True


class SimWorker:
    """One simulator worker's reset/step RPCs (``SIM.reset``, ``SIM.step``). ``call(key, request,
    reply_cls, timeout)`` is the bus's; each call runs on a helper thread so that the worker's loss (``presence``) ends the wait
    within ``poll_s`` with :class:`EnvLost` instead of after ``timeout``. A call is never resent."""

    def __init__(self, call: Callable[..., Any], rig: str, timeout: float, presence: WorkerPresence | None = None, poll_s: float = 0.05,
                 stop: threading.Event | None = None):
        self.call, self.rig, self.timeout, self.presence, self.poll_s = call, rig, timeout, presence, poll_s
        self.stop = stop or threading.Event()  # set (Ctrl-C): the call in flight is left, Stopped
        self._reset, self._step = SIM.reset.key(rig), SIM.step.key(rig)
        self._pool = ThreadPoolExecutor(1, thread_name_prefix=f"rpc-{rig}")

    @property
    def available(self) -> bool:
        return self.presence is None or self.presence.up(self.rig)

    def _call(self, key: str, request: Any, what: str) -> RobotState:
        if self.presence is None:
            return check_state(self.call(key, request, RobotState, timeout=self.timeout), f"simulator {self.rig} ({what})")
        losses = self.presence.losses[self.rig]
        if not self.presence.wait_up(self.rig, FIRST_SIGHT_S):
            raise EnvLost(self.rig, "is not up")
        future = self._pool.submit(self.call, key, request, RobotState, timeout=self.timeout)
        while True:
            try:
                return check_state(future.result(timeout=self.poll_s), f"simulator {self.rig} ({what})")
            except FutureTimeout:
                if self.stop.is_set():
                    raise Stopped(f"stopped during {what} on {self.rig}") from None
                if self.presence.losses[self.rig] != losses:
                    self._pool.shutdown(wait=False)  # the abandoned call ends with its own timeout
                    self._pool = ThreadPoolExecutor(1, thread_name_prefix=f"rpc-{self.rig}")
                    raise EnvLost(self.rig, f"lost during {what} (its liveliness token went away)") from None

    def reset(self, task: str, seed: int, variation: dict) -> RobotState:
        return self._call(self._reset, ResetRequest(task=task, seed=seed, variation=variation), "reset")

    def step(self, u: np.ndarray) -> RobotState:
        return self._call(self._step, StepRequest(u=u), "step")


class SimEnv:
    """A RolloutEnv over one simulator worker; every reset restores the run's scene (``scene_seed``)."""

    def __init__(self, client: SimClient, task: str, scene_seed: int, variation: dict | None = None):
        get_task(task)
        self.client, self.task, self.scene_seed, self.variation = client, task, scene_seed, dict(variation or {})
        self.steps = 0
        self.applied: np.ndarray | None = None  # the action the simulator applied in the last step

    @property
    def available(self) -> bool:
        return getattr(self.client, "available", True)

    def reset(self, seed: int) -> np.ndarray:  # noqa: ARG002 - the rollout seed only drives exploration noise
        self.applied = None
        return robot_features(self.client.reset(self.task, self.scene_seed, self.variation))

    def step(self, u: np.ndarray) -> np.ndarray:
        """Send ``u``; the reply's ``applied`` (after the simulator's limits) is kept in :attr:`applied`."""
        self.steps += 1
        msg = self.client.step(np.asarray(u, np.float64))
        self.applied = np.asarray(msg.applied, np.float64).copy()
        return robot_features(msg)


def stand_in_reference(x0: np.ndarray, T: int, offset: tuple[float, float, float]) -> np.ndarray:
    """STAND-IN, for testing the loop only: the end effector moving in a straight line from its
    start by ``offset`` (m) over the episode, (T, 3)."""
    start = np.asarray(x0, float)[list(EE)]
    frac = (np.arange(1, T + 1) / T)[:, None]
    return start + frac * np.asarray(offset, float)


# --------------------------------------------------------------------------- the graph's state per step


class InvalidStep(EnvLost):
    """A step whose graph state never came, or came invalid (a perception stream or a node missing):
    the rollout is redone (as for a lost worker), never learned from with a made-up state."""

    def __init__(self, worker: str, why: str):
        super().__init__(worker, why)


class StageTimes:
    """Seconds per named stage (summed) and milliseconds per step per stage (kept), from any thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.seconds: dict[str, float] = {}
        self.per_step: dict[str, list[float]] = {}

    def add(self, stage: str, seconds: float) -> None:
        with self._lock:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + seconds

    def step(self, **ms: float) -> None:
        with self._lock:
            for k, v in ms.items():
                self.per_step.setdefault(k, []).append(float(v))

    def summary(self) -> dict[str, dict[str, float]]:
        """Per stage: median, 90th percentile and mean ms per step, and the number of steps."""
        with self._lock:
            return {k: {"median": round(float(np.median(v)), 2), "p90": round(float(np.percentile(v, 90)), 2),
                        "mean": round(float(np.mean(v)), 2), "n": len(v)} for k, v in self.per_step.items() if v}


class GraphStates:
    """The graph states of one rig as they arrive (``on_state``, a bus thread), found by (episode, step)."""

    def __init__(self, keep: int = 256) -> None:
        self._cond = threading.Condition()
        self._got: dict[tuple[int, int], Any] = {}
        self._keep = keep

    def on_state(self, msg) -> None:
        with self._cond:
            self._got[(int(msg.episode), int(msg.step))] = msg
            while len(self._got) > self._keep:
                self._got.pop(next(iter(self._got)))
            self._cond.notify_all()

    def wait(self, episode: int, step: int, timeout: float, stop: threading.Event | None = None):
        """The state of (``episode``, ``step``), waiting up to ``timeout`` s; None if it did not come."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while (episode, step) not in self._got:
                left = deadline - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    return None
                self._cond.wait(min(left, 0.05))
            return self._got.pop((episode, step))


class GraphEnv:
    """A RolloutEnv over one simulator worker whose state is the graph service's: after each reset
    and step the simulator's reply names (episode, step) - the reset's stamp and ``t`` - and the
    step's ``GraphState`` from ``veg/<rig>/graph/state`` is awaited, so the state of step t is in
    hand before action t. No state within ``timeout_s``, or an invalid one (a perception stream or
    a node missing): one log line naming what is missing, and :class:`InvalidStep`.

    ``status()`` (the sim's ``status`` procedure) is asked after an episode's last step; its success
    check goes into :attr:`outcomes` (for judging, never for learning)."""

    def __init__(self, client: SimClient, states: GraphStates, rig: str, task: str, scene_seed: int, variation: dict | None,
                 dim: int, timeout_s: float, times: StageTimes | None = None, status: Callable[[], Any] | None = None,
                 stop: threading.Event | None = None, state_key: str = "", perception: str = "") -> None:
        settings = get_task(task)
        self.client, self.states, self.rig, self.task, self.scene_seed = client, states, rig, task, scene_seed
        self.variation, self.dim, self.timeout_s = dict(variation or {}), dim, timeout_s
        self.T = settings.episode_length
        self.times = times or StageTimes()
        self.status, self.stop, self.state_key = status, stop, state_key or f"veg/{rig}/graph/state"
        self.perception = perception  # when given: the graph service must say it reads this perception
        self.episode = 0
        self.applied: np.ndarray | None = None
        self.last_state: np.ndarray | None = None  # after the episode's last action
        self.outcomes: list[bool] = []
        self.why: list[list[str]] = []  # per outcome: the clauses of the check that failed

    @property
    def available(self) -> bool:
        return getattr(self.client, "available", True)

    def _graph(self, msg: RobotState, t0: float) -> np.ndarray:
        t1 = time.perf_counter()
        gs = self.states.wait(self.episode, msg.t, self.timeout_s, self.stop)
        t2 = time.perf_counter()
        self.times.add("sim", t1 - t0)
        self.times.add("graph_wait", t2 - t1)
        if gs is None:
            if self.stop is not None and self.stop.is_set():
                raise Stopped(f"stopped waiting for the graph state of {self.rig}")
            why = f"step {msg.t}: no graph state on {self.state_key} within {self.timeout_s:g} s (is veg graph --rig {self.rig} running?)"
            log.warning("simulator worker %s %s: step invalid, its rollout is redone", self.rig, why)
            raise InvalidStep(self.rig, why)
        if not gs.valid:
            why = f"step {msg.t}: graph state invalid, missing: {', '.join(gs.missing) or 'a node (non-finite state)'}"
            log.warning("simulator worker %s %s: its rollout is redone", self.rig, why)
            raise InvalidStep(self.rig, why)
        if self.perception and gs.perception != self.perception:
            raise BadState(f"the graph service of {self.rig} reads {gs.perception or '?'} perception, the run is of {self.perception} "
                           f"perception: start it with --perception {self.perception}")
        x = np.asarray(gs.state, np.float64)
        if x.shape != (self.dim,):
            raise BadState(f"graph state of {self.rig} has {x.size} entries, the demonstration's layout {self.dim}: "
                           "the graph service reads another demonstration file")
        self.times.step(chain_ms=1000 * (t2 - t0), sim_ms=1000 * (t1 - t0), graph_wait_ms=1000 * (t2 - t1),
                        perception_wait_ms=gs.wait_ms, infer_ms=gs.infer_ms, graph_ms=gs.graph_ms)
        return x.copy()

    def reset(self, seed: int) -> np.ndarray:  # noqa: ARG002 - the rollout seed only drives exploration noise
        self.applied = self.last_state = None
        t0 = time.perf_counter()
        msg = self.client.reset(self.task, self.scene_seed, self.variation)
        self.episode = int(msg.header.stamp_ns)
        return self._graph(msg, t0)

    def step(self, u: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        msg = self.client.step(np.asarray(u, np.float64))
        self.applied = np.asarray(msg.applied, np.float64).copy()
        x = self._graph(msg, t0)
        if msg.t >= self.T:
            self.last_state = x
            if self.status is not None:
                st = self.status()
                self.outcomes.append(bool(st.success))
                self.why.append(list(st.failed))
        return x
