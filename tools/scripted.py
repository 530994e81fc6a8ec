"""Scripted robot executions from ground truth (a NAMED ORACLE), for evaluating the cost only.

``scripted_push`` is a closed-loop robot push on the demonstration's timing; ``scripted_stack`` is a ground-truth reference execution of the stacking task on the
simulated demonstrator's timing (``services.sim.demos._stack_script``), with variants that go
wrong on purpose, for the cost's evaluation (bench/graph.py, Figure 3).
"""

from __future__ import annotations

import numpy as np

from common.graph.nodes import GraphFrame
from common.graph.state import robot_frame
from common.tasks import get_task
from services.controller.oracle import OracleGraphEnv, objects

STACK_VARIANTS = ("correct", "wrong", "halfway", "cluttered", "held")


def _stack_schedule(o, r, z: float, lift: float, place: float):
    return [(0, None, 1), (5, (*o, z), 1), (8, (*o, z), 0), (10, (*o, z), 0), (13, (*o, lift), 0),
            (19, (*r, lift), 0), (22, (*r, place), 0), (23, (*r, place), 0), (25, (*r, place), 1),
            (27, (*r, place + 0.05), 1), (30, (*r, 0.15), 1)]


def _waypoint(schedule, start, k: int):
    pts = [(s, np.asarray(start if x is None else x, float), g) for s, x, g in schedule]
    for (s0, x0, g0), (s1, x1, g1) in zip(pts, pts[1:]):
        if s0 <= k <= s1:
            return x0 + (k - s0) / (s1 - s0) * (x1 - x0), (g0 if k < s1 else g1)
    return pts[-1][1], pts[-1][2]


def scripted_stack(node, seed: int, variant: str = "correct") -> tuple[list[GraphFrame], bool]:
    """Run one stacking execution on ``node`` (a ``services.sim.node.SimNode``), scene ``seed``.

    The grasp target follows waypoints over the block and ring's start positions (3 cm per
    step at most), the gripper opens/closes on the demonstration's steps. Variants: ``correct``;
    ``wrong`` (the same motions with block and ring swapped: grasps at the ring); ``halfway``
    (stops after 15 steps, block held in the air); ``cluttered`` (correct, 3 distractors);
    ``held`` (correct up to the release, then holds still). Returns the robot graph per state
    (reset + every step) and the simulator's success check at the end.
    """
    from services.sim import objects as obj
    from services.sim import tasks as tk

    if variant not in STACK_VARIANTS:
        raise ValueError(f"stack variant {variant!r}: expected one of {', '.join(STACK_VARIANTS)}")
    s = node.reset("stack", seed, {"clutter": 3} if variant == "cluttered" else None)
    geo = tk.block_geometry(node.variation.block)
    o, r = node.scene.start_xy["block"], node.scene.start_xy["ring"]
    if variant == "wrong":
        o, r = r, o
    z = min(0.013, geo.height / 2)
    sched = _stack_schedule(o, r, z, obj.RING.height + z + 0.05, obj.RING.height + z + 0.003)
    start = s.ee_position.copy()
    stop = {"halfway": 15, "held": 25}.get(variant, 10**9)
    max_t = node.settings.max_translation
    frames = [robot_frame(objects(node.ground_truth()), s)]
    g = 1.0
    for k in range(node.episode_length):
        a = np.zeros(4)
        if k < stop:
            tgt, g = _waypoint(sched, start, k + 1)
            a[:3] = np.clip(tgt - s.ee_position, -max_t, max_t)
        a[3] = g
        s = node.step(a)
        frames.append(robot_frame(objects(node.ground_truth()), s))
    return frames, node.success()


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
    return np.array(X), np.array(U), {"success": bool(env.outcomes and env.outcomes[-1]), **env.details()}
