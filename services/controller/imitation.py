"""The imitation loop (paper section 3.4): PILQR on the graph cost, judged on the policy's mean.

One loop for every run: ``veg imitate`` / ``veg controller`` over the bus (``app.py``, states from
the graph services) and the in-process harness with ground-truth perception, a NAMED ORACLE
(``oracle.py``, ``bench/imitate_oracle.py``). Per iteration: the policy's noise-free mean is
executed and costed (the policy kept is the best of those, by ``select``), then ``rollouts`` noisy
rollouts are collected and the policy updated. After the last update the kept policy's mean is
executed once more and judged by the simulator's own success check (which the controller never
learns from), and ``rollouts`` final noisy rollouts are judged beside it.

Every setting the loop uses is a field of :class:`ImitationSettings`; a task's departures from
the defaults are named in its entry of ``common.tasks.TASKS`` (``imitation``), never applied
where ``--help`` cannot see them. ``summary()`` writes all of them into ``summary.json``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, TypeVar

import numpy as np
from tqdm.auto import tqdm

from common.graph.cloning import clone_tilt_steps, clone_yaw_steps, final_object_error, follow_steps
from common.graph.timing import NEAR_M, hand_shift, pinch_points
from common.graph.demo import ImitationDemo
from common.gripper import wait_for_arrival
from common.tasks import ActionSpace, get_task
from services.controller.config import ControllerConfig, ImitationSettings
from services.controller.cost import Cost, FinalWeightedCost, evaluate_samples
from services.controller.node import BestPolicy, ControllerNode, rollout
from services.controller.policy import LinearGaussianPolicy
from services.controller.errors import EnvLost
from services.controller.faults import FaultLog
from services.controller.rollout import StageTimes

log = logging.getLogger("veg.controller")
T_ = TypeVar("T_")

def overlay(base: np.ndarray | None, top: np.ndarray | None) -> np.ndarray | None:
    """(T, 4) action plans with NaN where they say nothing: ``top`` where it says something, else ``base``."""
    if top is None or base is None:
        return base if top is None else top
    return np.where(np.isnan(top), base, top)


def cloned_tilt(demo: ImitationDemo) -> np.ndarray:
    """(T, 4) NaN but the tilt column: the demonstrator's hand turn per step, within the tilt limit."""
    task = get_task(demo.task)
    out = np.full((task.episode_length, task.action_dim), np.nan)
    out[:, 3] = np.clip(clone_tilt_steps(demo.plan.hand), -task.max_rotation, task.max_rotation)
    return out


def action_override(settings: ImitationSettings, demo: ImitationDemo, gripper: np.ndarray | None = None) -> np.ndarray | None:
    """The actions the policy does not choose, (T, 4), NaN where it does: the yaw cloned from the
    demonstration (push tasks, ``yaw`` 'clone'), the tilt (pour, ``tilt`` 'clone') and a fixed
    gripper schedule (stack tasks)."""
    task = get_task(demo.task)
    override = None
    if settings.yaw == "clone" and task.action_space is ActionSpace.PUSH:
        override = np.full((task.episode_length, task.action_dim), np.nan)
        override[:, 3] = np.clip(clone_yaw_steps(demo.plan.hand), -task.max_rotation, task.max_rotation)
    if settings.tilt == "clone" and task.action_space is ActionSpace.POUR:
        override = cloned_tilt(demo)
    return overlay(override, gripper)


def hand_path(demo: ImitationDemo) -> np.ndarray | None:
    """(T, 4) NaN but the xyz columns: the gripper's moves along the demonstrator's grip point (the
    registered, retimed plan's thumb-index midpoint, placed in the robot scene by the retiming's anchor)
    from the arm's grip point at reset, at the retiming's speed; only the hand's moves when the hand
    starts at an object and the gripper at the same one (it holds it already: pour, stack-simple).
    None when the demonstration was not retimed (the grip point at reset unknown)."""
    if demo.timing is None or demo.registration is None or "grip_start" not in demo.timing:
        return None
    plan, robot_start = demo.plan, demo.registration["robot_start"]
    shift = hand_shift(plan, demo.timing.get("by"), robot_start)
    if shift is None:
        return None
    start = np.asarray(demo.timing["grip_start"], float)
    pinch = pinch_points(plan) + shift
    first = np.flatnonzero(np.all(np.isfinite(pinch), axis=1))
    gap = [min(np.linalg.norm(np.asarray(v, float) - p) for v in robot_start.values()) for p in (start, pinch[first[0]])] if len(first) else [np.inf]
    holding = max(gap) < 1.5 * NEAR_M
    task = get_task(demo.task)
    out = np.full((task.episode_length, task.action_dim), np.nan)
    out[:, :3] = follow_steps(pinch, start, float(demo.timing["speed_m"]), keep_offset=holding)
    return out


def on_arrival(demo: ImitationDemo, gripper: np.ndarray | None) -> tuple[np.ndarray | None, list[tuple[int, int]]]:
    """The demonstration's gripper schedule (``gripper``: (T, 4), the command in column 3) with each
    change waiting until the grip point, following the hand's path (:func:`hand_path`), is where
    the change happens (``common.gripper.wait_for_arrival``); and the changes moved, (from, to).
    Unchanged where the plan gives no hand path."""
    moves = hand_path(demo) if gripper is not None else None
    if moves is None:
        return gripper, []
    start = np.asarray(demo.timing["grip_start"], float)
    pos = np.vstack([start, start + np.cumsum(moves[:, :3], axis=0)])
    out = np.array(gripper, float)
    out[:, 3], moved = wait_for_arrival(out[:, 3], pos)
    return out, moved


def initial_actions(settings: ImitationSettings, demo: ImitationDemo) -> np.ndarray | None:
    """The initial policy's mean actions where they are not zero, (T, 4) NaN elsewhere: pour's tilt
    (``tilt`` 'warm') from the demonstrator's hand turn, the moves along the hand's path (``path``
    'hand'); PILQR goes on from there."""
    out = None
    if settings.tilt == "warm" and get_task(demo.task).action_space is ActionSpace.POUR:
        out = cloned_tilt(demo)
    if settings.path == "hand":
        moves = hand_path(demo)
        if moves is not None:
            out = overlay(out, moves)
    return out


class LoopHooks:
    """What a caller adds to the loop (all optional): a report per iteration, and the moments around
    the final rollouts (the bus run records them)."""

    def iteration(self, i: int, rollout_cost: float, step_mult: float, row: dict) -> None:
        """After update ``i`` and its mean execution ``row``; may raise to stop the run."""

    def before_judging(self) -> None:
        """Before the kept policy's judged mean execution."""

    def before_final(self) -> None:
        """Before the final noisy rollouts."""

    def after_final(self) -> None:
        """After the final noisy rollouts (also when they fail)."""


@dataclass
class LoopResult:
    policy: LinearGaussianPolicy  # the kept policy
    history: list[dict]  # per iteration (0: the initial policy) its mean execution, and its rollouts' mean cost
    rollout_costs: list[float]  # the noisy rollouts' mean cost per update
    kept: int  # the iteration whose policy was kept
    first_success: int | None  # the first iteration whose mean execution succeeded (0: the initial policy's)
    judged: dict  # the kept policy's mean execution, judged
    noisy: list[bool]  # the final noisy rollouts' success checks
    noisy_cost: float  # their mean total cost
    controller: ControllerConfig


def on_live_worker(envs: Sequence, run: Callable[[Any], T_], settings: ImitationSettings, what: str, faults: FaultLog | None = None,
                   clock=time.monotonic, sleep=time.sleep) -> tuple[Any, T_]:
    """``run(env)`` on the first live worker: (env, its result). A worker lost or a step invalid on
    the way (a perception service paused or restarting) redoes it on the next live worker, after a
    wait that grows (0.5, 1, 2 ... 5 s), until ``mean_tries`` tries have failed AND ``mean_wait_s``
    has passed: then the last error stops the run. Each redo goes to ``faults``."""
    deadline = clock() + settings.mean_wait_s
    start = next((k for k, e in enumerate(envs) if getattr(e, "available", True)), 0)
    attempt = 0
    while True:
        live = [k for k in range(len(envs)) if getattr(envs[k], "available", True)] or list(range(len(envs)))
        k = next((k for k in live if k >= start), live[0])
        env = envs[k]
        try:
            return env, run(env)
        except EnvLost as e:  # InvalidStep included
            attempt += 1
            if faults is not None:
                faults.add("mean_execution_redone", getattr(env, "rig", e.worker), f"{what}: {e}", attempt=attempt)
            if attempt >= settings.mean_tries and clock() >= deadline:
                raise
            wait = min(0.5 * 2 ** (attempt - 1), 5.0, max(deadline - clock(), 0.0))
            log.warning("%s: %s is redone on the next live worker in %.1f s (try %d)", e, what, wait, attempt + 1)
            sleep(wait)
            start = k + 1 if k + 1 < len(envs) else 0


def execute_mean(envs: Sequence, policy: LinearGaussianPolicy, override: np.ndarray | None, settings: ImitationSettings, i: int,
                 faults: FaultLog | None = None, clock=time.monotonic, sleep=time.sleep) -> tuple[Any, np.ndarray, np.ndarray]:
    """The policy's noise-free mean executed on a live worker (:func:`on_live_worker`): (env, X, U)."""
    env, (X, U, _) = on_live_worker(envs, lambda e: rollout(e, policy, 0, np.zeros((policy.T, policy.dU)), override), settings,
                                    f"the mean execution of iteration {i}", faults, clock, sleep)
    return env, X, U


def _mean_execution(envs: Sequence, node: ControllerNode, cost: Cost, demo: ImitationDemo, settings: ImitationSettings, i: int,
                    faults: FaultLog | None = None) -> dict:
    env, X, U = execute_mean(envs, node.policy, node.override, settings, i, faults)
    per_step = cost.eval(X, U).l
    row = {"iteration": i, "mean_execution_cost": float(np.sum(per_step)), "success": bool(env.outcomes and env.outcomes[-1]),
           "failed": list(env.why[-1]) if getattr(env, "why", None) else [],
           "step_costs": [round(float(v), 6) for v in per_step]}
    row.update(getattr(env, "details", dict)())
    row["final_object_error_m"] = final_object_error(demo.layout, demo.plan, env.last_state)
    return row


def learn(settings: ImitationSettings, ccfg: ControllerConfig, envs: Sequence, cost: Cost, demo: ImitationDemo,
          override: np.ndarray | None = None, hooks: LoopHooks | None = None, times: StageTimes | None = None,
          progress: bool = False, faults: FaultLog | None = None,
          start_from: Callable[[np.ndarray], np.ndarray | None] | None = None) -> LoopResult:
    """The loop over ``envs`` (``RolloutEnv``s that keep ``outcomes``, the simulator's success check per finished
    episode, and ``last_state``, the state after the episode's last action). ``start_from(x0)``: more initial
    mean actions ((T, 4), NaN where none), from the first reset's state."""
    hooks, times = hooks or LoopHooks(), times or StageTimes()
    if settings.final_weight != 1.0:
        cost = FinalWeightedCost(cost, settings.final_weight)
    t0 = time.perf_counter()
    _, x0 = on_live_worker(list(envs), lambda e: np.asarray(e.reset(ccfg.seed), float), settings, "the first reset (the initial policy's x0)", faults)
    start = initial_actions(settings, demo)
    if start_from is not None:  # the caller's own start (TCN's gripper as it is at reset) where the settings give none
        start = overlay(start_from(x0), start)
    node = ControllerNode(ccfg, list(envs), cost, action_override=override, initial_actions=start, x0=x0)
    if faults is not None:
        node.on_lost = lambda e, k: faults.add("rollout_redone", e.worker, str(e), rollout=k)
    times.add("rollouts", time.perf_counter() - t0)
    best = BestPolicy()

    def evaluate(i: int, offer: bool = True) -> dict:
        t0 = time.perf_counter()
        row = _mean_execution(envs, node, cost, demo, settings, i, faults)
        times.add("evaluate", time.perf_counter() - t0)
        if offer:
            c = row["mean_execution_cost"]
            best.offer(i, node.policy, c if settings.select == "cost" else row["final_object_error_m"] + 1e-6 * c)
        return row

    history, rollout_costs = [evaluate(0)], []
    first_success = 0 if history[0]["success"] else None  # 0: the initial policy, from the demonstration, succeeds as it is
    bar = tqdm(total=settings.iterations, desc=f"{ccfg.algorithm} {demo.task}", disable=not progress)
    for i in range(1, settings.iterations + 1):
        if faults is not None:
            faults.iteration = i
        t0 = time.perf_counter()
        samples = node.collect()
        t1 = time.perf_counter()
        node.policy, info = node.optimizer.update(node.policy, samples, cost)
        times.add("rollouts", t1 - t0)
        times.add("update", time.perf_counter() - t1)
        history[-1]["rollout_cost"] = float(info.mean_cost)
        rollout_costs.append(float(info.mean_cost))
        row = evaluate(i)
        history.append(row)
        if row["success"] and first_success is None:
            first_success = i
        bar.update(1)
        bar.set_postfix(cost=f"{row['mean_execution_cost']:.4g}", success=row["success"])
        hooks.iteration(i, float(info.mean_cost), float(info.step_mult), row)
        if settings.stop_on_success and row["success"]:
            break
    bar.close()
    if settings.keep_best and best.policy is not None:
        node.policy = best.policy
    kept = best.iteration if settings.keep_best else history[-1]["iteration"]
    t0 = time.perf_counter()
    hooks.before_judging()
    judged = evaluate(kept, offer=False)
    for e in envs:
        e.outcomes.clear()
    hooks.before_final()
    try:
        samples = node.collect()  # the final noisy rollouts, each judged by the simulator's check
    finally:
        hooks.after_final()
    noisy = [bool(o) for e in envs for o in e.outcomes]
    noisy_costs, _ = evaluate_samples(cost, samples.X, samples.U)
    times.add("final", time.perf_counter() - t0)
    return LoopResult(node.policy, history, rollout_costs, kept, first_success, judged, noisy,
                      float(noisy_costs.sum(axis=1).mean()), ccfg)


def summary(result: LoopResult, settings: ImitationSettings, demo: ImitationDemo, /, *, seed: int, perception: str,
            times: StageTimes, wall_s: float, **more: Any) -> dict[str, Any]:
    """The run's ``summary.json``: outcome first, then every setting the loop used, then its history."""
    j = result.judged
    out: dict[str, Any] = {
        "task": demo.task, "success": j["success"], "failed": j.get("failed", []), "seed": seed, "perception": perception, "cost": "graph",
        "iterations": len(result.history) - 1, "first_success_iteration": result.first_success, "kept_iteration": result.kept,
        "final_cost": j["mean_execution_cost"], "final_object_error_m": j["final_object_error_m"],
        "block_error_m": j.get("block_error_m"), "block_offset_m": j.get("block_offset_m"),
        "noisy_success_share": float(np.mean(result.noisy)) if result.noisy else None, "noisy_rollout_cost": result.noisy_cost,
        "wall_s": round(wall_s, 1),
        "settings": asdict(settings), "algorithm": settings.algorithm, "rollouts": result.controller.rollouts,
        "init_var": list(result.controller.init_var),
        "demo_seed": demo.seed, "demo_perception": demo.perception, "registration": demo.registration,
        "retiming": None if demo.timing is None else {k: demo.timing[k] for k in ("reach_steps", "speed_m", "changed")},
        "gripper": demo.gripper,
        "start_yaw": demo.yaw, "graph": asdict(demo.config), "edge_weights": asdict(demo.weights),
        "stage_s": {k: round(v, 2) for k, v in times.seconds.items()}, "step_ms": times.summary(),
        "history": result.history, "layout": demo.layout.describe(),
    }
    out.update(more)
    return out
