"""What the robot copies from the demonstrator outright, and how far its final arrangement is from the demonstration's.

The graph cost cannot see everything: a closed gripper's yaw (its fingertips coincide) and whether the
demonstrator pushed with pinched fingers are cloned from the demonstration (paper 3.3 clones the gripper;
the yaw is a named extension); a pour's tilt can start from the hand's own turn (``clone_tilt_steps``) and the gripper's moves from the
hand's path (``follow_steps``). ``final_object_error`` judges a run in graph terms, without the simulator's
success check: the controller keeps the policy whose mean execution ends nearest the demonstration.
"""

from __future__ import annotations

import numpy as np

from common.graph.attention import DemoPlan
from common.graph.nodes import GraphLayout

GRIP_THRESHOLD = 0.04  # m: thumb-index tip distance below which the demonstrator pinches


def clone_gripper(apertures: np.ndarray, anchors: np.ndarray, threshold: float = GRIP_THRESHOLD) -> str:
    """'closed' when the demonstrator's fingers are pinched (aperture below ``threshold``) on most
    of the steps its anchor moves where the aperture was measured (their median), else 'open'
    (behavioural cloning of the gripper, paper 3.3). A missing reading (NaN) decides nothing; with
    none measured, 'open'. A vote, not every step: from a camera away from the default the network
    read a pinch drifting from 1.5 to 4.8 cm, and the three readings above 4 cm turned it 'open'."""
    moving = np.asarray(anchors, bool).any(axis=1)
    a = np.asarray(apertures, float)[moving] if moving.any() else np.asarray(apertures, float)
    a = a[np.isfinite(a)]
    return "closed" if a.size and float(np.median(a)) < threshold else "open"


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
    coincide), so a learned yaw would be noise the cost never corrects."""
    d = np.asarray(hand, float)[:, 1, :2] - np.asarray(hand, float)[:, 0, :2]
    a = np.arctan2(d[:, 1], d[:, 0])
    steps = (np.diff(a) + np.pi / 2) % np.pi - np.pi / 2
    return np.append(np.where(np.isfinite(steps), steps, 0.0), 0.0)


def clone_tilt_steps(hand: np.ndarray) -> np.ndarray:
    """(T,) how far the demonstrator's hand turns about the table's x axis from step t to t + 1 (rad,
    the last 0; positive tips the top towards -y, as the pour action's tilt does): the x part of the
    rotation vector of ``timing.hand_rotations``; zeros when fewer than two steps see the hand. A
    held can turns with the hand."""
    from scipy.spatial.transform import Rotation

    from common.graph.timing import hand_rotations

    R = hand_rotations(hand)
    if R is None:
        return np.zeros(len(hand))
    return np.append(Rotation.from_matrix(R).as_rotvec()[:, 0], 0.0)


def follow_steps(path: np.ndarray, start: np.ndarray, speed: float, keep_offset: bool = False) -> np.ndarray:
    """(T, 3) per-step displacements that take a point from ``start`` along ``path`` (T, 3; NaN rows
    bridged), each axis at most ``speed`` a step (the last step 0): where the path goes, or with
    ``keep_offset`` the path's own displacements from its first point (the gripper already holds what
    the hand holds: only the hand's moves, not its place on the object)."""
    path = np.asarray(path, float)
    start = np.asarray(start, float)
    T = len(path)
    seen = np.all(np.isfinite(path), axis=1)
    if not seen.any() or not np.all(np.isfinite(start)):
        return np.zeros((T, 3))
    idx = np.arange(T)
    path = np.stack([np.interp(idx, idx[seen], path[seen, j]) for j in range(3)], axis=1)
    target = start + (path - path[0]) if keep_offset else path
    steps, pos = np.zeros((T, 3)), start.copy()
    for t in range(T - 1):
        steps[t] = np.clip(target[t + 1] - pos, -speed, speed)
        pos = pos + steps[t]
    return steps


def final_object_error(layout: GraphLayout, plan: DemoPlan, x_end: np.ndarray) -> float:
    """How far the robot's final arrangement of objects is from the demonstration's (graph terms,
    no success check): the sum over object edges of the last step's anchor of
    ``|(x_I,o - x_I,a) - (x_D,o - x_D,a)|`` (m), from the state after the episode's last action."""
    a = plan.names[int(np.flatnonzero(plan.anchors[-1])[0])] if plan.anchors[-1].any() else layout.anchors[-1]
    pos = {n: plan.objects[-1, j] for j, n in enumerate(plan.names)}
    err = 0.0
    for b in layout.vector_blocks():
        if b.kind == "object" and b.anchor == a:
            err += float(np.linalg.norm(x_end[layout.slices[b]] - (pos[b.node] - pos[a])))
    return err
