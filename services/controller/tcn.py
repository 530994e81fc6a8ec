"""The TCN baseline on the controller's side (``veg imitate --cost tcn``; paper section 4).

Before the workers: the task's TCN model (``veg train tcn``, cached by task and scene) and the
demonstration recording's embedding per episode step (``veg tcn targets``, ``<out>/tcn_targets.npz``),
each its own process. In the loop: each worker's graph service appends its frame's embedding ``z``
to the state (``veg graph --embedding``); PILQR sees the robot's features and ``z`` only
(:class:`ProjectedEnv`; the graph's part stays in the full state, for the report's object error), and
the cost is the paper's ``alpha |z - w_t|^2 + beta sqrt(gamma + |z - w_t|^2)`` with alpha 1, beta
0.001, gamma 1e-5 (:func:`tcn_cost`). Nothing is cloned from the demonstration (no gripper
schedule, yaw, tilt or hand path: TCN has none of VEG's parse); the kept policy is the one of lowest
mean-execution cost (``select cost``), as TCN knows no objects. On the stacking tasks, where VEG's
gripper is the demonstration's schedule, TCN's gripper is learned: its command starts as the gripper
is at reset (open; closed on the block stack-simple starts with) and PILQR explores it with the
variance the task's limits allow a command in [0, 1] (0.25², :func:`tcn_gripper`); the appendix's
gains give it none, and with none the gripper never let go.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from common.graph.carry import OPEN_ABOVE_M
from common.robot_features import ROBOT_DIM
from common.tasks import ActionSpace, get_task
from services.controller.cost import CostGroup, StateTargetCost
from services.controller.recorded import Cache, veg_command
from services.controller.run_config import TCN_DIM, RunConfig

ALPHA, BETA, GAMMA = 1.0, 0.001, 1e-5  # the paper's TCN cost


def tcn_settings(settings):
    """The loop's settings for TCN: nothing taken from VEG's parse of the demonstration."""
    return replace(settings, yaw="learn", tilt="learn", path="hold", select="cost")


GRIPPER_VAR = 0.25 ** 2  # common.tasks.TaskSettings.exploration_var's cap for a command in [0, 1]
OPEN_M = OPEN_ABOVE_M  # a finger opening above this at reset: the gripper starts open
GRIPPER = 12  # the gripper opening's index in the robot features (common.robot_features)


def tcn_gripper(ccfg, task: str):
    """TCN's controller settings: on a stacking task the gripper command explored (:data:`GRIPPER_VAR`
    times the loop's scale of the task's variance, as the other dimensions); else ``ccfg`` as it is."""
    if get_task(task).action_space is not ActionSpace.STACK:
        return ccfg
    var = list(ccfg.init_var)
    scale = max((v / t for v, t in zip(var[:3], get_task(task).exploration_var()[:3]) if t > 0), default=1.0)
    var[3] = GRIPPER_VAR * scale
    return replace(ccfg, init_var=tuple(var))


def gripper_at_reset(task: str, x0: np.ndarray) -> np.ndarray | None:
    """(T, 4) NaN but the gripper column: the command that keeps the gripper as it is at reset (1 open; 0 closed
    on what it holds), TCN's start on a stacking task; None on the others."""
    settings = get_task(task)
    if settings.action_space is not ActionSpace.STACK:
        return None
    out = np.full((settings.episode_length, settings.action_dim), np.nan)
    out[:, 3] = 1.0 if float(x0[GRIPPER]) > OPEN_M else 0.0
    return out


def train_tcn(config: RunConfig, say: Callable[[str], None], stop: threading.Event | None = None, echo=None) -> Path:
    """The TCN model of the run's task and scene variation: ``veg train tcn``, cached by what it is trained on."""
    import json

    cache = Cache(config.cache)
    if cache.folder is not None:
        cache.folder.mkdir(parents=True, exist_ok=True)
    argv = ["train", "tcn", "--task", config.task, "--variation", json.dumps(config.variation), "--steps", str(config.tcn_steps)]
    model, have = cache.path("tcn", {"train": argv}, ".pt", Path(config.out_dir) / "tcn.pt")
    if have:
        say(f"TCN model: cached {model} (trained before for this task and scene), training skipped")
        return model
    say(f"training the TCN baseline's embedding for {config.task} (10 simulated videos, 3 views each, {config.tcn_steps} steps) -> {model}")
    got = veg_command(*argv, "--out", str(model), "--no-progress", stop=stop, echo=echo)
    cache.keep(model, {"train": argv}, got)
    return model


def targets_path(config: RunConfig) -> Path:
    return Path(config.out_dir) / "tcn_targets.npz"


def make_targets(config: RunConfig, recording: str, T: int, say: Callable[[str], None], stop: threading.Event | None = None) -> Path:
    """``veg tcn targets``: the demonstration's embedding per episode step -> ``<out>/tcn_targets.npz``."""
    out = targets_path(config)
    say(f"embedding the demonstration {recording} with the TCN model {config.tcn_model} ({T} steps) -> {out}")
    veg_command("tcn", "targets", "--model", config.tcn_model, "--demo", recording, "--steps", str(T), "--camera", config.camera,
                "--out", str(out), stop=stop)
    return out


def load_targets(path: Path, T: int) -> np.ndarray:
    """(T, TCN_DIM) targets from ``make_targets``; ValueError naming what does not fit."""
    if not path.is_file():
        raise ValueError(f"{path}: no TCN targets (veg imitate --cost tcn makes them from the demonstration recording)")
    with np.load(path) as f:
        w = np.asarray(f["w"], float)
    if w.shape != (T, TCN_DIM) or not np.all(np.isfinite(w)):
        raise ValueError(f"{path}: TCN targets of shape {w.shape}, expected ({T}, {TCN_DIM}) and finite")
    return w


def tcn_cost(w: np.ndarray, action_weight: float = 1e-3) -> StateTargetCost:
    """The paper's TCN cost on the projected state (robot features, then z): weight * (0.5 l2 |d|^2 + l1 sqrt(alpha + |d|^2))
    with l2 = 2 ALPHA, l1 = BETA, alpha = GAMMA."""
    idx = tuple(range(ROBOT_DIM, ROBOT_DIM + TCN_DIM))
    return StateTargetCost({"tcn": CostGroup(idx=idx, target=np.asarray(w, float), weight=1.0, l1=BETA, l2=2.0 * ALPHA, alpha=GAMMA)},
                           action_weight=action_weight)


class ProjectedEnv:
    """A worker's environment whose states PILQR sees as ``x[keep]`` (the robot's features and z); everything
    else (``last_state``, ``outcomes``, ``rig`` ...) is the wrapped environment's, the full graph state included."""

    def __init__(self, env, keep: np.ndarray) -> None:
        self.__dict__["_env"], self.__dict__["keep"] = env, np.asarray(keep, int)

    def reset(self, seed: int) -> np.ndarray:
        return self._env.reset(seed)[self.keep]

    def step(self, u: np.ndarray) -> np.ndarray:
        return self._env.step(u)[self.keep]

    def __getattr__(self, name: str):
        return getattr(self._env, name)

    def __setattr__(self, name: str, value) -> None:
        setattr(self._env, name, value)


def keep_indices(graph_dim: int) -> np.ndarray:
    """The robot's features and the embedding the graph service appends after the graph's ``graph_dim`` values."""
    return np.r_[np.arange(ROBOT_DIM), graph_dim + np.arange(TCN_DIM)]
