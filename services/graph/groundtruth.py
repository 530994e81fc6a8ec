"""Ground-truth perception, a NAMED ORACLE: graph frames from the simulator's ground truth.

For evaluation and named ablations only (``--perception groundtruth``), never a default once
learned perception exists. Object nodes are the simulator's object base positions, the
demonstrator's hand nodes the simulated hand's keypoints; the robot's gripper nodes come by
forward kinematics of its state, as with learned perception.

``scripted_stack`` is a ground-truth reference execution of the stacking task on the
simulated demonstrator's timing (``services.sim.demos._stack_script``), with variants that go
wrong on purpose, for the cost's evaluation (bench/graph.py, Figure 3).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from services.graph.node import DEMO_HAND, GraphFrame, ObjectNode
from services.graph.state import robot_frame

PERCEPTION = "groundtruth"
STACK_VARIANTS = ("correct", "wrong", "halfway", "cluttered", "held")


def objects(gt: Mapping[str, Any]) -> dict[str, ObjectNode]:
    """Every simulated object (task objects and distractors) as an object node."""
    return {n: ObjectNode(n, np.asarray(pose, float)[:3]) for n, pose in gt["objects"].items()}


def demo_tracks(frames: list[Mapping[str, Any]], roles: tuple[str, ...], dt: float):
    """(names, tracks (T, n, 3), hand (T, 3, 3), stamps) of a demonstration's ground truth, one
    dict (``SimNode.ground_truth()``) per state; ``roles`` picks the task objects (e.g. block, ring)."""
    names = tuple(frames[0]["roles"][r] for r in roles)
    tracks = np.array([[f["objects"][n][:3] for n in names] for f in frames], float)
    hand = np.array([[f["hand"][k] for k in DEMO_HAND] for f in frames], float)
    return names, tracks, hand, np.arange(len(frames)) * dt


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
