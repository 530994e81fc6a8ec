"""Imitation with GROUND-TRUTH PERCEPTION, a NAMED ORACLE, in one process (no bus).

The imitation loop (``imitation.learn``, the one ``veg imitate`` runs) on an in-process simulator
(``services.sim.api``) whose graph state comes from the simulator's ground truth:

1. a simulated demonstration (the hand, demo rig) is recorded in-process, its ground truth (object
   centres, hand keypoints) turned into the demonstration graph (``attention.plan``: anchors,
   resampled to the episode), the gripper and start yaw cloned from the demonstrator's pinch
   (``common.graph.cloning``) and the demonstration registered onto the robot scene's start
   arrangement of objects, read from ITS GROUND TRUTH (:func:`record_groundtruth`);
2. the loop on :class:`OracleGraphEnv`: a simulator episode whose state is the robot features
   followed by the graph state computed from the episode's ground truth at every step.

``veg imitate --perception groundtruth`` is the same over the bus; ``--demo-groundtruth`` uses
:func:`record_groundtruth` for the demonstration side only. Perception is ``"groundtruth"``
everywhere it is named.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from common.graph.attention import plan
from common.graph.cloning import clone_yaw
from common.graph.config import GraphConfig
from common.graph.demo import ImitationDemo, robot_gripper
from common.graph.nodes import DEMO_HAND, GraphLayout, ObjectNode
from common.graph.state import full_state, robot_frame
from common.gripper import demo_gripper_schedule, demo_states
from common.robot_features import ROBOT_DIM, robot_features
from common.tasks import ActionSpace, get_task
from services.controller.imitation import ImitationSettings, LoopHooks, LoopResult, action_override, learn, on_arrival, summary
from services.controller.rollout import StageTimes
from services.sim import api as sim_api

PERCEPTION = "groundtruth"
PUSH_MOTION_THRESHOLD = 0.01  # m/s: the hand pushes the block at ~2 cm/s
ROLES = {"push-straight": ("block", "ring"), "push-direction-change": ("block", "ring"),
         "push-straight-grasped": ("block", "ring"), "stack": ("block", "ring"), "stack-simple": ("block", "ring")}
GRIPPERS = ("clone", "open", "closed", "task")


def objects(gt: Mapping[str, Any]) -> dict[str, ObjectNode]:
    """Every simulated object (task objects and distractors) of a ground-truth dict as an object node."""
    return {n: ObjectNode(n, np.asarray(pose, float)[:3]) for n, pose in gt["objects"].items()}


def demo_tracks(frames: list[Mapping[str, Any]], roles: tuple[str, ...], dt: float):
    """(names, tracks (T, n, 3), hand (T, 3, 3), stamps) of a demonstration's ground truth, one
    dict (``SimNode.ground_truth()``) per state; ``roles`` picks the task objects (e.g. block, ring)."""
    names = tuple(frames[0]["roles"][r] for r in roles)
    tracks = np.array([[f["objects"][n][:3] for n in names] for f in frames], float)
    hand = np.array([[f["hand"][k] for k in DEMO_HAND] for f in frames], float)
    return names, tracks, hand, np.arange(len(frames)) * dt


@dataclass(frozen=True)
class OracleRun:
    """One run of the harness: the demonstration's side (these fields) and the loop's (``loop``)."""

    task: str = "push-straight"
    seed: int = 0  # robot scene seed (start perturbation) and exploration noise
    demo_seed: int = 7  # scene seed of the demonstration
    demo_nominal: bool = False  # the demonstration in the task's nominal scene (no start perturbation)
    hand: bool = True  # hand edges (False: weight 0, an ablation)
    gripper: str = "clone"  # "clone" (from the demonstrator's pinch), "open", "closed", "task"
    align: bool = True  # register the demonstration onto the robot scene's start arrangement
    # No wrist edge: the simulated demonstrator's wrist keypoint sits ~6 cm across the push and
    # ~8 cm above the pinch (palm geometry), a place no gripper node has.
    graph: GraphConfig = field(default_factory=lambda: GraphConfig(motion_threshold=PUSH_MOTION_THRESHOLD, wrist_edge=False))
    loop: ImitationSettings | None = None  # None: the task's (ImitationSettings.for_task)

    def __post_init__(self) -> None:
        if self.task not in ROLES:
            raise ValueError(f"task {self.task!r}: the ground-truth demonstration is recorded for {', '.join(ROLES)}")
        if self.gripper not in GRIPPERS:
            raise ValueError(f"gripper {self.gripper!r}: expected one of {', '.join(GRIPPERS)}")
        if self.seed < 0 or self.demo_seed < 0:
            raise ValueError("seeds >= 0")
        if self.loop is None:
            object.__setattr__(self, "loop", ImitationSettings.for_task(self.task))

    @property
    def demo_variation(self) -> dict | None:
        """The demonstration scene's variation: the nominal scene (no start perturbation) or the seed's."""
        return {"perturbation_diameter": 0.0} if self.demo_nominal else None


def record_demo(sim, cfg: OracleRun) -> ImitationDemo:
    """Run the simulated demonstration of ``cfg.task`` (scene ``cfg.demo_seed``) on ``sim`` and build its
    graph from ground truth, unregistered. The episode's state x_t (before action t) meets demo frame t."""
    task = get_task(cfg.task)
    T = task.episode_length
    frames = [sim.ground_truth() for _ in sim_api.run_demonstration(sim, cfg.task, cfg.demo_seed, cfg.demo_variation)]
    names, tracks, hand, stamps = demo_tracks(frames[:T], ROLES[cfg.task], task.dt)
    p = plan(names, tracks, hand, stamps, T, cfg.graph)
    layout = GraphLayout(names, p.anchor_order(), cfg.graph.wrist_edge, ROBOT_DIM)
    apertures = np.array([f["aperture"] for f in frames[:T]], float)
    gripper, yaw = robot_gripper(cfg.task, apertures, p.anchors), clone_yaw(p.hand, p.anchors)
    if cfg.gripper != "clone":  # an ablation: the gripper named, the task's start yaw
        gripper, yaw = cfg.gripper, None
    weights = task.edge_weights if cfg.hand else replace(task.edge_weights, hand=0.0)
    if weights.point > 0:
        raise ValueError(f"task {cfg.task}: point edges weigh {weights.point}; ground-truth perception has no point nodes")
    return ImitationDemo(cfg.task, PERCEPTION, cfg.demo_seed, p, layout, weights, cfg.graph, gripper, yaw, apertures)


def groundtruth_start(sim, demo: ImitationDemo, scene_seed: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The robot scene's start positions of the demonstration's objects, from ground truth (named oracle),
    and the robot's grip point at reset (its own state)."""
    arm = sim.reset(demo.task, scene_seed)
    gt = sim.ground_truth()
    return {n: np.asarray(gt["objects"][n][:3], float) for n in demo.plan.names if n in gt["objects"]}, np.asarray(arm.ee_position, float)


def onto_robot(sim, demo: ImitationDemo, scene_seed: int) -> tuple[ImitationDemo, float]:
    """``demo`` registered onto the robot scene ``scene_seed``'s start arrangement (ground truth) and
    retimed to what the robot can follow from its start (``ImitationDemo.retimed``); and the turn (rad)."""
    start, grip = groundtruth_start(sim, demo, scene_seed)
    demo, turned = demo.registered(start, PERCEPTION)
    return demo.retimed(grip), turned


def gripper_override(demo: ImitationDemo, apertures: np.ndarray | None) -> np.ndarray | None:
    """Stack tasks: the gripper schedule cloned from the demonstration's per-frame ground-truth
    ``apertures`` (``common.gripper.demo_states``) on the demonstration's (retimed) time axis, each
    change once the gripper is there (``imitation.on_arrival``)."""
    if get_task(demo.task).action_space is not ActionSpace.STACK or apertures is None:
        return None
    states, _ = demo_states(apertures)
    override = demo_gripper_schedule(states, demo.task, None, demo.timing["times"] if demo.timing else None)[1]
    return on_arrival(demo, override)[0]  # each change once the gripper is there, as a bus run's (prepare.resolve_gripper)


def record_groundtruth(task: str, scene_seed: int, log=None, align: bool = True) -> ImitationDemo:
    """NAMED ORACLE: the simulated hand's demonstration of ``task`` through ground-truth perception, with
    :class:`OracleRun`'s settings, registered onto the robot scene ``scene_seed``'s start arrangement from
    its ground truth (``align=False``: unregistered, for registration from perceived positions)."""
    cfg = OracleRun(task=task, seed=scene_seed)
    with sim_api.SimNode() as sim:
        demo = record_demo(sim, cfg)
        if cfg.align and align:
            demo, turned = onto_robot(sim, demo, scene_seed)
            if log:
                log(f"demonstration turned by {np.degrees(turned):.1f} deg onto the robot scene (ground truth: named oracle)")
    return demo


class OracleGraphEnv:
    """A ``RolloutEnv`` over an in-process simulator: every reset restores scene ``scene_seed``; the state
    is robot features + the graph state from the episode's ground truth (named oracle). Like the bus's
    ``GraphEnv`` it keeps :attr:`outcomes` (the success check per finished episode), :attr:`last_state`
    and :attr:`applied` (the action the simulator applied after each step)."""

    def __init__(self, node, demo: ImitationDemo, scene_seed: int, variation: dict | None = None,
                 times: StageTimes | None = None) -> None:
        self.node, self.demo, self.scene_seed = node, demo, int(scene_seed)
        self.variation = demo.robot_variation(variation)
        self.times = times or StageTimes()
        self.T = get_task(demo.task).episode_length
        self.applied: np.ndarray | None = None
        self.last_state: np.ndarray | None = None
        self.outcomes: list[bool] = []
        self.why: list[list[str]] = []  # per outcome: the clauses of the check that failed

    def state(self, s) -> np.ndarray:
        t0 = time.perf_counter()
        lay = self.demo.layout
        x = full_state(robot_features(s), robot_frame(objects(self.node.ground_truth()), s), lay)
        # No point nodes in this oracle (the push tasks' point edges weigh 0: no edge): phi reads 0
        # so that the dynamics fit sees finite states; any other missing node is an error.
        for b in lay.point_blocks():
            x[lay.slices[b]] = 0.0
        if not np.all(np.isfinite(x)):
            raise RuntimeError(f"oracle graph state has missing nodes at t={s.t}: "
                               f"{[d for d, v in zip(lay.describe(), x[lay.start:]) if not np.isfinite(v)]}")
        self.times.add("graph_state", time.perf_counter() - t0)
        return x

    def reset(self, seed: int) -> np.ndarray:  # noqa: ARG002 - the rollout seed only drives exploration noise
        t0 = time.perf_counter()
        s = self.node.reset(self.demo.task, self.scene_seed, self.variation)
        self.times.add("sim", time.perf_counter() - t0)
        self.applied = self.last_state = None
        return self.state(s)

    def step(self, u: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        s = self.node.step(np.asarray(u, float))
        self.times.add("sim", time.perf_counter() - t0)
        self.applied = np.asarray(s.applied, float).copy()
        x = self.state(s)
        if s.t >= self.T:
            self.last_state = x
            v = self.node.verdict()
            self.outcomes.append(bool(v.success))
            self.why.append(list(v.failed))
        return x

    def details(self) -> dict[str, Any]:
        """After an episode: the block's distance to its goal, and its offset beyond the goal along the
        push (+) and to its left (+), for the harness's report (not for learning)."""
        g = self.node.ground_truth()
        if g.get("goal") is None:
            return {}
        b = np.asarray(g["objects"][g["roles"]["block"]][:2], float)
        goal = np.asarray(g["goal"], float)[:2]
        u = goal - self.node.scene.start_xy["block"]
        u = u / np.linalg.norm(u)
        d = b - goal
        return {"block_error_m": float(np.linalg.norm(b - goal)),
                "block_offset_m": [round(float(d @ u), 4), round(float(u[0] * d[1] - u[1] * d[0]), 4)]}


def run(cfg: OracleRun, out_dir: str | Path | None = None, progress: bool = False, log=print) -> dict[str, Any]:
    """One harness run; returns the summary (also written to ``out_dir`` with ``cost.png`` and ``policy.npz``)."""
    from services.controller.outputs import write_outputs

    t_start = time.perf_counter()
    times = StageTimes()
    loop = cfg.loop
    with sim_api.SimNode() as sim:
        t0 = time.perf_counter()
        demo = record_demo(sim, cfg)
        apertures = demo.apertures  # per demonstration frame (= plan step here), before any retiming
        times.add("demo", time.perf_counter() - t0)
        turned = 0.0
        if cfg.align:
            demo, turned = onto_robot(sim, demo, cfg.seed)
        env = OracleGraphEnv(sim, demo, cfg.seed, times=times)
        ccfg = loop.controller_config(cfg.task, cfg.seed, workers=1)

        class Log(LoopHooks):
            def iteration(self, i: int, rollout_cost: float, step_mult: float, row: dict) -> None:
                if log:
                    log(f"  iter {i:2d}: rollouts' cost {rollout_cost:8.3f}  mean execution cost {row['mean_execution_cost']:8.3f}  "
                        f"success={row['success']}  block error {100 * row.get('block_error_m', np.nan):5.1f} cm  "
                        f"final objects vs demo {100 * row['final_object_error_m']:5.1f} cm")

        override = action_override(loop, demo, gripper_override(demo, apertures))
        result: LoopResult = learn(loop, ccfg, [env], demo.cost(), demo, override, Log(), times, progress)
    out = summary(result, loop, demo, seed=cfg.seed, perception=PERCEPTION, times=times, wall_s=time.perf_counter() - t_start,
                  demo_nominal=cfg.demo_nominal, align=cfg.align, aligned_by_rad=turned, hand_edges=cfg.hand)
    if out_dir is not None:
        write_outputs(Path(out_dir), out, result, f"{cfg.task} seed {cfg.seed}: graph cost, perception=groundtruth (oracle)")
    return out

