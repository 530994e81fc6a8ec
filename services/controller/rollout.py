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

import re
from typing import Protocol

import numpy as np

from common.messages import RobotState
from common.tasks import ActionSpace, get_task

# Layout of the robot-state vector (the graph's features will be appended after it).
JOINTS = tuple(range(0, 7))
EE = (7, 8, 9)
YAW, TILT, GRIPPER = 10, 11, 12
ROBOT_DIM = 13


def robot_features(msg: RobotState) -> np.ndarray:
    """The state vector of a RobotState: joints (7), ee xyz (3), yaw, tilt, gripper opening."""
    joints = np.zeros(7)
    n = min(7, msg.joint_positions.size)
    joints[:n] = msg.joint_positions[:n]
    return np.concatenate([joints, msg.ee_position, [msg.ee_yaw, msg.ee_tilt, msg.gripper]]).astype(np.float64)


class SimClient(Protocol):
    """What the controller needs of one simulator worker (the wiring calls its RPCs)."""

    def reset(self, task: str, seed: int, variation: dict) -> RobotState: ...

    def step(self, u: np.ndarray) -> RobotState: ...


class SimEnv:
    """A RolloutEnv over one simulator worker; every reset restores the run's scene (``scene_seed``)."""

    def __init__(self, client: SimClient, task: str, scene_seed: int, variation: dict | None = None):
        get_task(task)
        self.client, self.task, self.scene_seed, self.variation = client, task, scene_seed, dict(variation or {})
        self.steps = 0
        self.applied: np.ndarray | None = None  # the action the simulator applied in the last step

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


_SCHEDULE = re.compile(r"^\s*(open|closed|[01](?:\.\d+)?)\s*\*\s*(\d+)\s*$")


def gripper_schedule(text: str, task: str) -> np.ndarray | None:
    """``"open*12,closed*18"`` -> a (T, 4) action override (NaN where the policy acts, the gripper
    command in column 3). None for an empty text. The sequence must cover the episode."""
    if not text:
        return None
    settings = get_task(task)
    if settings.action_space != ActionSpace.STACK:
        raise ValueError(f"gripper schedule: task {task} has no gripper action ({settings.action_space.value})")
    values: list[float] = []
    for part in text.split(","):
        m = _SCHEDULE.match(part)
        if not m:
            raise ValueError(f"gripper schedule part {part!r}: expected open*N, closed*N or VALUE*N")
        v = {"open": 1.0, "closed": 0.0}.get(m.group(1))
        values += [float(m.group(1)) if v is None else v] * int(m.group(2))
    if len(values) != settings.episode_length:
        raise ValueError(f"gripper schedule covers {len(values)} steps, task {task} has {settings.episode_length}")
    override = np.full((settings.episode_length, 4), np.nan)
    override[:, 3] = values
    return override


def schedule_from_apertures(apertures: np.ndarray, threshold: float) -> np.ndarray:
    """Open (1) / closed (0) per step from the demonstrator's thumb-index distances: the paper's
    thresholding, for the hands service to feed."""
    return (np.asarray(apertures, float) > threshold).astype(float)

