"""Imitation with GROUND-TRUTH PERCEPTION, a NAMED ORACLE, in one process (no bus).

The graph cost and the controller learning together before any detector exists:

1. a simulated demonstration (the hand, demo rig of ``services.sim``) is recorded in-process,
   its ground truth (object centres, hand keypoints; ``SimNode.ground_truth``) turned into the
   demonstration graph sequence (``attention.plan``: anchors, resampled to the episode);
2. the robot's gripper for a task without a gripper action (pushing) is cloned from the
   demonstrator's pinch, as the paper does for grasping: closed when the thumb-index aperture
   stays below ``GRIP_THRESHOLD`` while the anchor moves (the demonstrator pushes with pinched
   fingers), else open; and its start yaw puts the finger axis along the thumb -> index axis
   (closed fingers side by side across the push, as thumb and index are: their front faces
   then sit ~1 cm ahead of the grasp target, where the pinch has its tips; at the task's
   default yaw the closed fingers lie along the push and their front face is ~2.7 cm ahead,
   which the graph cost cannot see, the closed tips coinciding);
   The demonstration is registered to the robot scene's start arrangement of objects
   (``align_demo`` -> ``attention.register_plan``: rotation-aware offsets), and the yaw
   actions are cloned from the pinch axis's turn per step (``clone_yaw_steps``, an action
   override), the closed gripper's yaw being invisible to the graph;
3. PILQR (``services.controller``) on :class:`OracleGraphEnv`: a simulator episode whose state
   is the robot features followed by the graph state (``state.full_state``) computed from the
   robot episode's ground truth at every step, and whose cost is :class:`cost.GraphCost`;
4. judged by the simulator's own success check on one noise-free execution of the policy's mean
   (the share of the final noisy rollouts that succeed beside it).

The controller never sees the success check: the policy kept (``BestPolicy``) is the one whose
noise-free mean execution cost least under the graph cost. Outputs like the controller's:
``summary.json`` and ``cost.png``. Perception is ``"groundtruth"`` everywhere it is named.
"""

from __future__ import annotations

import json
import time
from collections import defaultdict
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from common.tasks import ActionSpace, EdgeWeights, get_task
from services.controller.config import DYNAMICS_ACTIONS, ControllerConfig
from services.controller.cost import FinalWeightedCost, evaluate_samples
from services.controller.node import BestPolicy, ControllerNode, rollout
from services.controller.rollout import ROBOT_DIM, robot_features
from services.graph import groundtruth as gt
from services.graph.attention import DemoPlan, plan, register_plan
from services.graph.config import GraphConfig
from services.graph.cost import GraphCost
from services.graph.node import GraphLayout
from services.graph.state import full_state, robot_frame

PERCEPTION = gt.PERCEPTION  # "groundtruth"
PUSH_MOTION_THRESHOLD = 0.01  # m/s, see OracleRun.graph
EXPLORATION_SCALE = 4.0 / 9.0  # see OracleRun.init_var_scale
GRIP_THRESHOLD = 0.04  # m: thumb-index tip distance below which the demonstrator pinches
ROLES = {"push-straight": ("block", "ring"), "push-direction-change": ("block", "ring"),
         "push-straight-grasped": ("block", "ring")}


class Timer:
    """Seconds per named stage, summed."""

    def __init__(self) -> None:
        self.s: dict[str, float] = defaultdict(float)

    def add(self, stage: str, t0: float) -> float:
        t = time.perf_counter()
        self.s[stage] += t - t0
        return t


@dataclass(frozen=True)
class OracleDemo:
    """The demonstration as the graph sees it: ground-truth tracks resampled to the episode."""

    task: str
    seed: int
    plan: DemoPlan
    layout: GraphLayout
    apertures: np.ndarray  # (T,) thumb-index tip distance per step (m)
    gripper: str  # the robot's gripper cloned from the demonstration: "open" or "closed"
    yaw: float | None = None  # the robot's start yaw cloned from the demonstrator's pinch axis (None: task's)
    yaw_steps: np.ndarray | None = None  # (T,) the pinch axis's turn per step (rad), cloned as yaw actions


def clone_gripper(apertures: np.ndarray, anchors: np.ndarray, threshold: float = GRIP_THRESHOLD) -> str:
    """'closed' when the demonstrator's fingers are pinched (aperture below ``threshold``) on
    every step its anchor moves, else 'open' (behavioural cloning of the gripper, paper 3.3)."""
    moving = np.asarray(anchors, bool).any(axis=1)
    a = np.asarray(apertures, float)[moving] if moving.any() else np.asarray(apertures, float)
    return "closed" if np.all(a < threshold) else "open"


def clone_yaw(hand: np.ndarray, anchors: np.ndarray) -> float:
    """Start yaw of a downward Panda hand whose finger axis (the hand's y axis, (sin, -cos) of the
    yaw) lies along the demonstrator's thumb -> index axis while its anchor moves, in [-pi/2, pi/2)
    (the parallel gripper is symmetric)."""
    moving = np.asarray(anchors, bool).any(axis=1)
    d = (hand[:, 1] - hand[:, 0])[moving if moving.any() else slice(None), :2]
    d = d * np.sign(d @ d[0])[:, None]  # one sense for all steps
    v = d.mean(axis=0)
    return float((np.arctan2(v[1], v[0]) + np.pi) % np.pi - np.pi / 2)


def clone_yaw_steps(hand: np.ndarray) -> np.ndarray:
    """(T,) the demonstrator's thumb -> index axis turn about z from step t to t + 1 (rad, the
    last 0), each wrapped into [-pi/2, pi/2) (the parallel gripper is symmetric): the yaw actions
    cloned from the demonstration. The graph cannot see a closed gripper's yaw (its fingertips
    coincide), so a learned yaw would be noise the cost never corrects; like the gripper, it is
    behaviourally cloned (paper 3.3 clones the gripper; the yaw is a named extension)."""
    d = np.asarray(hand, float)[:, 1, :2] - np.asarray(hand, float)[:, 0, :2]
    a = np.arctan2(d[:, 1], d[:, 0])
    steps = (np.diff(a) + np.pi / 2) % np.pi - np.pi / 2
    return np.append(np.where(np.isfinite(steps), steps, 0.0), 0.0)


def record_demo(node, task: str, seed: int, config: GraphConfig = GraphConfig(),
                variation: dict | None = None) -> OracleDemo:
    """Run the simulated demonstration of ``task`` (scene ``seed``) on ``node`` and build its graph
    sequence from ground truth. The episode's state x_t (before action t) meets demo frame t."""
    from services.sim.node import run_demonstration

    if task not in ROLES:
        raise ValueError(f"oracle imitation: task {task!r} not supported; supported: {', '.join(ROLES)}")
    T = get_task(task).episode_length
    frames = [node.ground_truth() for _ in run_demonstration(node, task, seed, variation)]
    names, tracks, hand, stamps = gt.demo_tracks(frames[:T], ROLES[task], get_task(task).dt)
    p = plan(names, tracks, hand, stamps, T, config)
    layout = GraphLayout(names, p.anchor_order(), config.wrist_edge, ROBOT_DIM)
    apertures = np.array([f["aperture"] for f in frames[:T]], float)
    gripper = clone_gripper(apertures, p.anchors)
    if get_task(task).action_space is ActionSpace.STACK:
        gripper = "task"  # a gripper action exists: the policy (or its schedule) drives it
    return OracleDemo(task, seed, p, layout, apertures, gripper, clone_yaw(p.hand, p.anchors), clone_yaw_steps(p.hand))


class OracleGraphEnv:
    """A ``RolloutEnv`` over an in-process ``SimNode``: every reset restores scene ``scene_seed``;
    the state is robot features + the graph state from the episode's ground truth (named oracle).

    After each step :attr:`applied` holds the action the simulator applied (its limits).
    """

    def __init__(self, node, demo: OracleDemo, scene_seed: int, variation: dict | None = None,
                 timer: Timer | None = None) -> None:
        self.node, self.demo, self.scene_seed = node, demo, int(scene_seed)
        self.variation = dict(variation or {})
        if demo.gripper != "task":
            self.variation.setdefault("robot_gripper", demo.gripper)
        if demo.yaw is not None:
            self.variation.setdefault("robot_yaw", demo.yaw)
        self.timer = timer or Timer()
        self.applied: np.ndarray | None = None

    def _state(self, s) -> np.ndarray:
        t0 = time.perf_counter()
        lay = self.demo.layout
        x = full_state(robot_features(s), robot_frame(gt.objects(self.node.ground_truth()), s), lay)
        # No point nodes in this oracle (the push tasks' point edges weigh 0: no edge): phi reads 0
        # so that the dynamics fit sees finite states; any other missing node is an error.
        for b in lay.point_blocks():
            x[lay.slices[b]] = 0.0
        if not np.all(np.isfinite(x)):
            raise RuntimeError(f"oracle graph state has missing nodes at t={s.t}: "
                               f"{[d for d, v in zip(lay.describe(), x[lay.start:]) if not np.isfinite(v)]}")
        self.timer.add("graph_state", t0)
        return x

    def reset(self, seed: int) -> np.ndarray:  # noqa: ARG002 - the rollout seed only drives exploration noise
        t0 = time.perf_counter()
        s = self.node.reset(self.demo.task, self.scene_seed, self.variation)
        self.timer.add("sim", t0)
        self.applied = None
        return self._state(s)

    def step(self, u: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        s = self.node.step(np.asarray(u, float))
        self.timer.add("sim", t0)
        self.applied = np.asarray(s.applied, float).copy()
        return self._state(s)

    def outcome(self) -> dict[str, Any]:
        """The simulator's success check after an episode, and the block's distance to its goal."""
        node = self.node
        g = node.ground_truth()
        out: dict[str, Any] = {"success": bool(node.success())}
        if g.get("goal") is not None:
            b = np.asarray(g["objects"][g["roles"]["block"]][:2], float)
            goal = np.asarray(g["goal"], float)[:2]
            out["block_error_m"] = float(np.linalg.norm(b - goal))
            u = goal - node.scene.start_xy["block"]
            u = u / np.linalg.norm(u)
            d = b - goal  # beyond the goal along the push (+), to its left (+)
            out["block_offset_m"] = [round(float(d @ u), 4), round(float(u[0] * d[1] - u[1] * d[0]), 4)]
        return out


PUSH_VARIANTS = ("correct", "short", "sideways")
SHORT_STOP = 12  # "short": the scripted push stops after this many steps (block partway)
SIDEWAYS = 0.06  # "sideways": the block's path ends this far (m) to the side of the goal


def _rot2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation about z taking the xy direction ``a`` onto ``b`` (3x3)."""
    c = float(np.arctan2(b[1], b[0]) - np.arctan2(a[1], a[0]))
    return np.array([[np.cos(c), -np.sin(c), 0.0], [np.sin(c), np.cos(c), 0.0], [0.0, 0.0, 1.0]])


def scripted_push(env: OracleGraphEnv, variant: str = "correct") -> tuple[np.ndarray, np.ndarray, dict]:
    """A ground-truth closed-loop robot push ON THE DEMONSTRATION'S TIMING, for evaluating the
    cost only (it reads the simulator's block pose and the demonstration's ground truth).

    At each step the block should have covered the demonstration block's share of its path; the
    grasp target goes where the demonstrator's thumb-index midpoint sits relative to its block
    (rotated onto the robot's push line) around where the robot's block should be, corrected
    sideways by the actual block's offset from its path. Variants: ``correct``; ``short`` (stops after ``SHORT_STOP`` steps);
    ``sideways`` (the path ends ``SIDEWAYS`` to the side of the goal). Returns X, U (as a
    rollout) and the simulator's outcome. (``services.sim.demos.robot_push_action`` pushes in
    9 steps where the demonstrator takes 24: the graph cost, which imitates timing too, ranks a
    push stopped partway below it.)"""
    if variant not in PUSH_VARIANTS:
        raise ValueError(f"push variant {variant!r}: expected one of {', '.join(PUSH_VARIANTS)}")
    st = get_task(env.demo.task)
    p = env.demo.plan
    T = st.episode_length
    j = p.names.index(env.demo.layout.anchors[0])
    db = p.objects[:, j]  # demo block per step
    dmid = 0.5 * (p.hand[:, 0] + p.hand[:, 1])
    dpath = db[-1, :2] - db[0, :2]
    frac = np.clip((db[:, :2] - db[0, :2]) @ dpath / max(float(dpath @ dpath), 1e-12), 0.0, 1.0)
    x = env.reset(0)
    g = env.node.ground_truth()
    name = g["roles"]["block"]
    o = np.asarray(g["objects"][name][:3], float)
    goal = np.asarray(g["goal"], float)[:2]
    path = goal - o[:2]
    if variant == "sideways":
        path = path + SIDEWAYS * np.array([-path[1], path[0]]) / np.linalg.norm(path)
    R = _rot2(dpath, path)
    u_dir = np.append(path / np.linalg.norm(path), 0.0)
    X, U = [], []
    for t in range(T):
        g = env.node.ground_truth()
        b = np.asarray(g["objects"][name][:3], float)
        ee = np.asarray(g["ee"][:3], float)
        k = min(t + 1, T - 1)
        want_block = o.copy()
        want_block[:2] += frac[k] * path
        ahead = float((want_block - b) @ u_dir)
        lateral = (want_block - b) - ahead * u_dir  # steer the block back onto its path
        target = want_block + R @ (dmid[k] - db[k]) + lateral
        target[2] = o[2] + (dmid[k] - db[k])[2]
        a = np.zeros(4)
        if not (variant == "short" and t >= SHORT_STOP):
            a[:3] = np.clip(target - ee, -st.max_translation, st.max_translation)
            # the hand's x axis along the push: closed fingers side by side across it, as the pinch
            yaw = float(np.arctan2(u_dir[1], u_dir[0]))
            a[3] = np.clip((yaw - env.node.robot_state().ee_yaw + np.pi) % (2 * np.pi) - np.pi,
                           -st.max_rotation, st.max_rotation)
        X.append(x), U.append(a)
        x = env.step(a)
    return np.array(X), np.array(U), env.outcome()


@dataclass(frozen=True)
class OracleRun:
    """Settings of one oracle imitation run."""

    task: str = "push-straight"
    seed: int = 0  # robot scene seed (start perturbation) and exploration noise
    demo_seed: int = 7  # scene seed of the demonstration
    demo_nominal: bool = False  # the demonstration in the task's nominal scene (no start perturbation)
    iterations: int = 10
    rollouts: int = 0  # 0: the task's
    hand: bool = True  # hand edges (False: weight 0, an ablation)
    gripper: str = "clone"  # "clone" (from the demonstrator's pinch), "open", "closed", "task"
    keep_best: bool = True
    final_weight: float = 1.0  # the last step's cost x this (GPS's final-step emphasis; 1: Eq. 1 as is)
    # Which policy to keep: "objects" - the mean execution ending nearest the demonstration's final
    # arrangement of objects (final_object_error; ties: the lower cost); "cost" - the lowest cost.
    select: str = "objects"
    align: bool = True  # register the demonstration to the robot scene's start arrangement (align_demo)
    yaw: str = "clone"  # "clone": yaw actions from the demonstrator's pinch axis (clone_yaw_steps); "learn"
    # The task's initial exploration variance x this. common.tasks caps each variance at
    # (limit / 2)^2 (1.5 cm std per step, ~5 % of first-iteration actions clamped); 4/9 makes it
    # (limit / 3)^2 (1 cm, ~0.3 % clamped), so the dynamics are fitted where the actions are applied.
    init_var_scale: float = EXPLORATION_SCALE
    # The actions PILQR's dynamics are fitted on (ControllerConfig.dynamics_actions): the policy's
    # commands; "applied" (after the simulator's limits) is the ablation that plateaued seed 2.
    dynamics_actions: str = "commanded"
    stop_on_success: bool = False  # stop once the mean execution succeeds (saves CPU; judged the same)
    # The hand pushes the block at ~2 cm/s: motion_threshold 1 cm/s (GraphConfig's default now).
    # No wrist edge: the simulated demonstrator's wrist keypoint sits ~6 cm across the push and
    # ~8 cm above the pinch (palm geometry), a place no gripper node has; its edge pulled the
    # gripper sideways and up while pushing (README, "Measured").
    graph: GraphConfig = field(default_factory=lambda: GraphConfig(motion_threshold=PUSH_MOTION_THRESHOLD,
                                                                   wrist_edge=False))

    def __post_init__(self) -> None:
        if self.task not in ROLES:
            raise ValueError(f"task {self.task!r}: oracle imitation supports {', '.join(ROLES)}")
        if self.gripper not in ("clone", "open", "closed", "task"):
            raise ValueError(f"gripper {self.gripper!r}: expected clone, open, closed or task")
        if self.select not in SELECT:
            raise ValueError(f"select {self.select!r}: expected one of {', '.join(SELECT)}")
        if self.yaw not in ("clone", "learn"):
            raise ValueError(f"yaw {self.yaw!r}: expected clone or learn")
        if self.dynamics_actions not in DYNAMICS_ACTIONS:
            raise ValueError(f"dynamics_actions {self.dynamics_actions!r}: expected one of {', '.join(DYNAMICS_ACTIONS)}")
        if not (np.isfinite(self.init_var_scale) and self.init_var_scale > 0):
            raise ValueError(f"init_var_scale {self.init_var_scale}: must be positive")
        if self.iterations < 1 or self.seed < 0 or self.demo_seed < 0:
            raise ValueError("iterations >= 1, seeds >= 0")

    @property
    def demo_variation(self) -> dict | None:
        """The demonstration scene's variation: the nominal scene (no start perturbation) or the seed's."""
        return {"perturbation_diameter": 0.0} if self.demo_nominal else None


def final_object_error(demo: OracleDemo, x_end: np.ndarray) -> float:
    """How far the robot's final arrangement of objects is from the demonstration's (graph terms,
    no success check): the sum over object edges of the last step's anchor of
    ``|(x_I,o - x_I,a) - (x_D,o - x_D,a)|`` (m), from the state after the episode's last action."""
    lay, p = demo.layout, demo.plan
    a = p.names[int(np.flatnonzero(p.anchors[-1])[0])] if p.anchors[-1].any() else lay.anchors[-1]  # p.anchors is per object of p.names
    pos = {n: p.objects[-1, j] for j, n in enumerate(p.names)}
    err = 0.0
    for b in lay.vector_blocks():
        if b.kind == "object" and b.anchor == a:
            err += float(np.linalg.norm(x_end[lay.slices[b]] - (pos[b.node] - pos[a])))
    return err


def align_demo(demo: OracleDemo, robot_gt: dict) -> tuple[OracleDemo, float]:
    """The demonstration registered to the robot scene (``attention.register_plan``): turned about
    z around its anchor's start so that its start arrangement of objects lies on the robot
    scene's at reset (perception terms, no goal). The cloned start yaw turns with it. Returns
    the turned demonstration and the angle (rad)."""
    robot = {n: np.asarray(robot_gt["objects"][n][:3], float) for n in demo.plan.names if n in robot_gt["objects"]}
    plan, ang = register_plan(demo.plan, robot)
    yaw = None if demo.yaw is None else float((demo.yaw + ang + np.pi / 2) % np.pi - np.pi / 2)
    return replace(demo, plan=plan, yaw=yaw), ang


SELECT = ("objects", "cost")


def _mean_execution(env: OracleGraphEnv, node: ControllerNode, cost) -> tuple[float, dict]:
    pol = node.policy
    X, U, _ = rollout(env, pol, 0, np.zeros((pol.T, pol.dU)), node.override)
    c = cost.eval(X, U)
    end = env._state(env.node.robot_state())
    return float(np.sum(c.l)), {**env.outcome(), "final_object_error_m": final_object_error(env.demo, end)}


def run(cfg: OracleRun, out_dir: str | Path | None = None, progress: bool = False, log=print) -> dict[str, Any]:
    """One oracle imitation run; returns the summary (also written to ``out_dir``)."""
    from services.sim.node import SimNode

    t_start = time.perf_counter()
    timer = Timer()
    task = get_task(cfg.task)
    weights = task.edge_weights if cfg.hand else replace(task.edge_weights, hand=0.0)
    if weights.point > 0:
        raise ValueError(f"task {cfg.task}: point edges weigh {weights.point}, and this oracle has no point nodes")
    with SimNode() as sim:
        t0 = time.perf_counter()
        demo = record_demo(sim, cfg.task, cfg.demo_seed, cfg.graph,
                           cfg.demo_variation)
        if cfg.gripper != "clone":  # an ablation: the gripper named, the task's start yaw
            demo = replace(demo, gripper=cfg.gripper, yaw=None)
        timer.add("demo", t0)
        turned = 0.0
        if cfg.align:
            sim.reset(cfg.task, cfg.seed)
            demo, turned = align_demo(demo, sim.ground_truth())
        cost = GraphCost(demo.layout, demo.plan, weights, cfg.graph)
        if cfg.final_weight != 1.0:
            cost = FinalWeightedCost(cost, cfg.final_weight)
        env = OracleGraphEnv(sim, demo, cfg.seed, timer=timer)
        extra = {"rollouts": cfg.rollouts} if cfg.rollouts else {}
        var = tuple(cfg.init_var_scale * v for v in task.exploration_var())
        ccfg = ControllerConfig.for_task(cfg.task, iterations=cfg.iterations, seed=cfg.seed, max_workers=1,
                                         keep_best=cfg.keep_best, init_var=var, dynamics_actions=cfg.dynamics_actions, **extra)
        override = None
        if cfg.yaw == "clone" and task.action_space is ActionSpace.PUSH and demo.yaw_steps is not None:
            override = np.full((task.episode_length, task.action_dim), np.nan)
            override[:, 3] = np.clip(demo.yaw_steps, -task.max_rotation, task.max_rotation)
        node = ControllerNode(ccfg, [env], cost, action_override=override)
        best = BestPolicy()
        history: list[dict[str, Any]] = []
        first_success = None

        def evaluate(i: int) -> dict:
            t0 = time.perf_counter()
            c, o = _mean_execution(env, node, cost)
            timer.add("evaluate", t0)
            best.offer(i, node.policy, c if cfg.select == "cost" else o["final_object_error_m"] + 1e-6 * c)
            return {"iteration": i, "mean_execution_cost": c, **o}

        row = evaluate(0)
        history.append(row)
        for i in range(1, cfg.iterations + 1):
            t0 = time.perf_counter()
            samples = node.collect()
            t0 = timer.add("rollouts", t0)
            node.policy, info = node.optimizer.update(node.policy, samples, cost)
            timer.add("update", t0)
            history[-1]["rollout_cost"] = info.mean_cost
            row = evaluate(i)
            history.append(row)
            if log:
                log(f"  iter {i:2d}: rollouts' cost {info.mean_cost:8.3f}  mean execution cost "
                    f"{row['mean_execution_cost']:8.3f}  success={row['success']}  block error "
                    f"{100 * row.get('block_error_m', np.nan):5.1f} cm  final objects vs demo "
                    f"{100 * row['final_object_error_m']:5.1f} cm")
            if row["success"] and first_success is None:
                first_success = i
            if cfg.stop_on_success and row["success"]:
                break
        if cfg.keep_best and best.policy is not None:
            node.policy = best.policy
        kept = best.iteration if cfg.keep_best else history[-1]["iteration"]
        t0 = time.perf_counter()
        final_cost, final = _mean_execution(env, node, cost)
        pol, N = node.policy, node.config.rollouts
        noise = node.rng.standard_normal((N, pol.T, pol.dU))
        X, U, noisy = [], [], []
        for n in range(N):  # the final noisy rollouts, each judged by the simulator's check
            x, u, _ = rollout(env, pol, 0, noise[n], node.override)
            X.append(x), U.append(u), noisy.append(env.outcome()["success"])
        noisy_costs, _ = evaluate_samples(cost, np.stack(X), np.stack(U))
        timer.add("final", t0)
    summary = {
        "task": cfg.task, "perception": PERCEPTION, "seed": cfg.seed, "demo_seed": cfg.demo_seed, "demo_nominal": cfg.demo_nominal,
        "success": bool(final["success"]), "block_error_m": final.get("block_error_m"),
        "block_offset_m": final.get("block_offset_m"), "final_object_error_m": final["final_object_error_m"],
        "iterations": len(history) - 1, "first_success_iteration": first_success, "kept_iteration": kept,
        "final_cost": final_cost, "noisy_success_share": float(np.mean(noisy)),
        "noisy_rollout_cost": float(noisy_costs.sum(axis=1).mean()),
        "select": cfg.select, "align": cfg.align, "aligned_by_rad": turned, "yaw": cfg.yaw, "init_var_scale": cfg.init_var_scale, "dynamics_actions": cfg.dynamics_actions, "final_weight": cfg.final_weight, "hand_edges": cfg.hand, "gripper": demo.gripper, "start_yaw": demo.yaw, "keep_best": cfg.keep_best,
        "wall_s": time.perf_counter() - t_start, "stage_s": {k: round(v, 3) for k, v in timer.s.items()},
        "history": history, "graph": asdict(cfg.graph), "layout": demo.layout.describe(),
    }
    if out_dir is not None:
        write_outputs(summary, out_dir)
        node.policy.save(Path(out_dir) / "policy.npz")
    return summary


def write_outputs(summary: dict[str, Any], out_dir: str | Path) -> Path:
    """``summary.json`` and ``cost.png`` (mean-execution and rollout cost per iteration)."""
    from services.controller.plot import plot_cost_curve

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    h = summary["history"]
    curves = {"mean execution": np.array([r["mean_execution_cost"] for r in h])}
    rc = [r.get("rollout_cost", np.nan) for r in h]
    if np.isfinite(rc).any():
        curves["noisy rollouts (mean)"] = np.array(rc, float)
    plot_cost_curve(curves, out / "cost.png",
                    f"{summary['task']} seed {summary['seed']}: graph cost, perception=groundtruth (oracle)")
    return out
