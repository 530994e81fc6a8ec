"""The controller's side of the rollout loop, free of Zenoh: the simulator as a RolloutEnv.

Until the graph service exists the state is the robot's own (joint angles, end-effector
position, yaw, tilt, gripper), and learning is driven by :func:`stand_in_reference`, a
plainly named stand-in cost target computed from the robot's state, for testing the loop
only: it says nothing about imitation quality.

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

from .config import gripper_schedule  # noqa: F401 - re-exported: the schedule is parsed with the run's config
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


def schedule_from_apertures(apertures: np.ndarray, threshold: float) -> np.ndarray:
    """Open (1) / closed (0) per step from the demonstrator's thumb-index distances: the paper's
    thresholding, for the hands service to feed."""
    return (np.asarray(apertures, float) > threshold).astype(float)

