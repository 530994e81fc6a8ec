"""The demonstration's plan retimed to what the robot can follow.

The plan (``attention.plan``) puts episode step k at demonstration time k / (T - 1) of its length,
and the cloned gripper schedule (``common.gripper.episode_states``) sits on the same axis. A person's
hand starts next to the object and can move faster than the robot's per-step limit; a robot that
starts farther away cannot be where the hand was when the hand closed on the block, so a gripper that
closes on the demonstration's clock closes on air (stack, seed 101: the robot starts 19 cm from the
block and needs at least 7 steps, the hand grasps at step 5).

:func:`feasible_times` gives each episode step the plan time it should show instead: a *reach*
prefix that holds the plan's first step while the robot covers the distance the hand did not need
to, then the plan with every interval at least as long as the hand's displacement over it takes at
``speed``; the intervals where the hand waits (a grasp closing, a pause) give back the time, down to
``min_share`` of their length, so the episode's length is kept. The reach is the shortest (in half
steps) with which the robot, moving at ``speed``, can be where the hand is at every step after it
where the hand is at an object (``engaged``). A plan
the robot can already follow is returned unchanged (the identity). The cost's targets
(:func:`retime_plan`) and the gripper schedule (``episode_states(times=...)``) both read the
retimed axis, so the close stays where the hand is on the block.
"""

from __future__ import annotations

import numpy as np

from common.graph.attention import DemoPlan

SPEED_SHARE = 0.8  # of the task's per-step translation limit (per axis): what the arm follows with its lag limit
MIN_SHARE = 0.5  # a waiting interval keeps at least this share of its length


def _durations(step: np.ndarray, speed: float, reach: float, budget: float, min_share: float, held: np.ndarray) -> np.ndarray:
    """Each interval's length in episode steps, the reach taking ``reach`` of the ``budget``; the
    ``held`` intervals (the hand at an object) no faster than ``speed``, the others as the hand went."""
    fast = np.where(held, step / speed, 0.0)
    need = np.maximum(fast, min_share)
    want = np.maximum(fast, 1.0)
    room = budget - reach
    if room <= need.sum():  # not even the waits shortened make room: everything at its need, squeezed
        return need * (max(room, 0.0) / need.sum())
    slack = want - need
    share = 1.0 if slack.sum() <= 0 else min(1.0, (room - need.sum()) / slack.sum())
    return need + share * slack


def _times(durations: np.ndarray, reach: float, T: int) -> np.ndarray:
    edges = reach + np.concatenate([[0.0], np.cumsum(durations)])  # episode time of each plan step
    return np.interp(np.arange(T, dtype=float), edges, np.arange(T, dtype=float), left=0.0, right=T - 1.0)


def _pinch_at(pinch: np.ndarray, times: np.ndarray) -> np.ndarray:
    lo = np.floor(times).astype(int)
    hi = np.minimum(lo + 1, len(pinch) - 1)
    f = (times - lo)[:, None]
    return (1 - f) * pinch[lo] + f * pinch[hi]


def feasible_times(pinch: np.ndarray, start: np.ndarray, speed: float, engaged: np.ndarray | None = None,
                   min_share: float = MIN_SHARE, max_reach_share: float = 0.5) -> tuple[np.ndarray, float]:
    """Plan time (in plan steps, [0, T - 1]) of each of the episode's T steps, and the reach (steps).

    ``pinch`` (T, 3): the demonstrator's grip point (thumb-index midpoint) per plan step in the robot
    scene's frame (NaN: not seen, bridged); ``start``: the robot's grip point at reset; ``speed``: m
    per step the robot can be asked to move; ``engaged`` (T,) bool: the plan steps where the robot
    must be where the hand is (at an object, moving one; None: every step). Where the hand only
    approaches (a hover), the robot may still be on its way."""
    pinch = np.asarray(pinch, float)
    start = np.asarray(start, float)
    T = len(pinch)
    if pinch.shape != (T, 3) or start.shape != (3,) or T < 2:
        raise ValueError(f"feasible times: pinch must be (T >= 2, 3) and start (3,), got {pinch.shape} and {start.shape}")
    if not (np.isfinite(speed) and speed > 0) or not 0 < min_share <= 1:
        raise ValueError(f"feasible times: speed {speed} must be > 0 and min_share {min_share} in (0, 1]")
    seen = np.all(np.isfinite(pinch), axis=1)
    if not seen.any() or not np.all(np.isfinite(start)):
        return np.arange(T, dtype=float), 0.0
    idx = np.arange(T)
    pinch = np.stack([np.interp(idx, idx[seen], pinch[seen, j]) for j in range(3)], axis=1)
    step = np.linalg.norm(np.diff(pinch, axis=0), axis=1)
    budget = T - 1.0
    k = np.arange(T, dtype=float)
    engaged = np.ones(T, bool) if engaged is None else np.asarray(engaged, bool)
    if engaged.shape != (T,):
        raise ValueError(f"feasible times: engaged must be ({T},), got {engaged.shape}")
    if not engaged.any():
        engaged = np.ones(T, bool)
    held = engaged[:-1] | engaged[1:]
    best = None
    for reach in np.arange(0.0, max_reach_share * budget + 1e-9, 0.5):
        times = _times(_durations(step, speed, reach, budget, min_share, held), reach, T)
        shown = np.rint(times).astype(int)  # the plan step each episode step shows
        gap = np.linalg.norm(_pinch_at(pinch, times) - start, axis=1) - k * speed
        late = float(np.max(np.where(engaged[shown] & (k > reach), gap, -np.inf), initial=-np.inf))
        if best is None or late < best[0] - 1e-9:
            best = (late, times, float(reach))
        if late <= 1e-9:
            break
    _, times, reach = best
    if reach == 0.0 and np.all(step[held] <= speed):
        return np.arange(T, dtype=float), 0.0
    return times, reach


def retime_plan(p: DemoPlan, times: np.ndarray) -> DemoPlan:
    """The plan read at fractional plan ``times`` (T,): positions interpolated linearly (NaN where a
    neighbouring step misses the node, as ``attention.plan``), anchors from the nearest step."""
    times = np.asarray(times, float)
    T = p.objects.shape[0]
    if times.shape != (T,) or np.any(times < 0) or np.any(times > T - 1) or np.any(np.diff(times) < 0):
        raise ValueError(f"retime plan: times must be ({T},), non-decreasing, in [0, {T - 1}]")
    lo = np.minimum(np.floor(times).astype(int), T - 1)
    hi = np.minimum(lo + 1, T - 1)
    f = times - lo

    def at(x: np.ndarray) -> np.ndarray:
        fx = f.reshape((-1,) + (1,) * (x.ndim - 1))
        exact = np.isclose(f, 0.0).reshape(fx.shape)
        return np.where(exact, x[lo], (1 - fx) * x[lo] + fx * x[hi])

    nearest = np.where(f < 0.5, lo, hi)
    return DemoPlan(p.names, at(p.objects), at(p.hand), p.anchors[nearest].copy())


NEAR_M = 0.05  # the hand this close to an object's centre is at it


def pinch_points(p: DemoPlan) -> np.ndarray:
    """(T, 3) the demonstrator's grip point per plan step: the thumb-index tips' midpoint."""
    return np.asarray(p.hand, float)[:, :2].mean(axis=1)


def engaged_steps(p: DemoPlan, near: float = NEAR_M) -> np.ndarray:
    """(T,) bool: plan steps where the grip point is within ``near`` of an object's centre (at it, holding
    or pushing it) - where the robot has to be where the hand is. (Not the anchors: attention keeps
    an object anchored through the whole of a demonstration that moves it.)"""
    d = np.linalg.norm(np.asarray(p.objects, float) - pinch_points(p)[:, None, :], axis=2)
    return np.any(np.nan_to_num(d, nan=np.inf) < near, axis=1)


def hand_rotations(hand: np.ndarray) -> np.ndarray | None:
    """(T - 1, 3, 3) the rigid rotation of the demonstrator's thumb tip, index tip and wrist over each
    interval (Kabsch), gaps bridged; None when fewer than two steps see the hand."""
    from common.matching import kabsch

    hand = np.asarray(hand, float)
    T = len(hand)
    flat = hand.reshape(T, -1)
    seen = np.all(np.isfinite(flat), axis=1)
    if seen.sum() < 2:
        return None
    idx = np.arange(T)
    hand = np.stack([np.interp(idx, idx[seen], flat[seen, j]) for j in range(flat.shape[1])], axis=1).reshape(T, -1, 3)
    return kabsch(hand[:-1], hand[1:])[0]


def hand_turns(p: DemoPlan) -> np.ndarray:
    """(T - 1,) how far the demonstrator's hand turns over each plan interval (rad): the angle of
    :func:`hand_rotations`; 0 where it cannot be told."""
    R = hand_rotations(p.hand)
    if R is None:
        return np.zeros(max(len(p.hand) - 1, 0))
    return np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0))


def hand_shift(p: DemoPlan, name: str, robot_start: dict) -> np.ndarray | None:
    """What places the plan's hand in the robot scene: the robot's start of object ``name`` minus the
    plan's first sighting of it; None when the plan never sees it or the robot start lacks it."""
    if name not in p.names or name not in robot_start:
        return None
    k = p.names.index(name)
    seen = np.flatnonzero(np.all(np.isfinite(p.objects[:, k]), axis=1))
    return np.asarray(robot_start[name], float) - p.objects[seen[0], k] if len(seen) else None


def turn_times(turns: np.ndarray, rate: float, moves: np.ndarray | None = None, speed: float = np.inf,
               min_share: float = MIN_SHARE) -> np.ndarray:
    """Plan time of each episode step when no interval may turn faster than ``rate`` (rad per step)
    nor, given the hand's ``moves`` (m per interval), move faster than ``speed``: a fast interval is
    stretched and those that need less than their length (the hand holding still) give it back, down
    to ``min_share``; the identity when every interval is within both."""
    turns = np.asarray(turns, float)
    T = len(turns) + 1
    if not (np.isfinite(rate) and rate > 0) or not speed > 0:
        raise ValueError(f"turn times: rate {rate} and speed {speed} must be > 0")
    moves = np.zeros_like(turns) if moves is None else np.nan_to_num(np.asarray(moves, float))
    if moves.shape != turns.shape:
        raise ValueError(f"turn times: {len(moves)} moves for {len(turns)} turns")
    need = np.maximum(turns / rate, moves / speed)  # steps each interval needs at the limits
    if T < 2 or np.all(need <= 1.0):
        return np.arange(T, dtype=float)
    return _times(_durations(need, 1.0, 0.0, T - 1.0, min_share, np.ones(T - 1, bool)), 0.0, T)
