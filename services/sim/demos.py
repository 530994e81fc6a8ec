"""Scripted behaviour: the demonstrator hand's trajectories and a robot reference policy.

A hand script is a list of :class:`Waypoint` s at step indices, computed from the
episode's actual start configuration, and interpolated linearly to one target per step
boundary (:func:`trajectory`); within a step the node interpolates per sub-step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.tasks import get_task
from services.sim import objects as obj
from services.sim import tasks as tk
from services.sim.config import SceneConfig
from services.sim.hand import MAX_APERTURE, MIN_APERTURE


@dataclass(frozen=True)
class Waypoint:
    """Hand target at step ``t``: grip point (table frame), yaw, tilt, aperture."""

    t: float
    pos: tuple[float, float, float]
    yaw: float
    tilt: float = 0.0
    aperture: float = MAX_APERTURE


FINGER_R = 0.0095  # thickest finger (thumb) radius
PUSH_Z = 0.008  # tip height while pushing
HOVER_Z = 0.12


def trajectory(waypoints: list[Waypoint], n_steps: int) -> np.ndarray:
    """(n_steps + 1, 6) rows [x, y, z, yaw, tilt, aperture] at step boundaries 0..n_steps."""
    ts = np.array([w.t for w in waypoints], dtype=float)
    if np.any(np.diff(ts) <= 0) or ts[0] != 0:
        raise ValueError(f"waypoint times must start at 0 and increase, got {ts.tolist()}")
    vals = np.array([[*w.pos, w.yaw, w.tilt, w.aperture] for w in waypoints], dtype=float)
    grid = np.arange(n_steps + 1, dtype=float)
    return np.stack([np.interp(grid, ts, vals[:, k]) for k in range(vals.shape[1])], axis=1)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)


def _wp(t: float, xy: np.ndarray, z: float, yaw: float, aperture: float, tilt: float = 0.0) -> Waypoint:
    return Waypoint(float(t), (float(xy[0]), float(xy[1]), float(z)), float(yaw), float(tilt), float(aperture))


def pusher_yaw(u: np.ndarray) -> float:
    """Yaw that puts the pinched thumb+index across the push direction, palm trailing."""
    return math.atan2(-u[1], -u[0]) - math.pi / 2


def pinch_yaw(block_yaw: float, direction: float, sides: int) -> float:
    """Yaw of a pinch across two opposite faces of a ``sides``-gon, nearest ``direction``."""
    step = 2 * math.pi / sides
    return block_yaw + round((direction - block_yaw) / step) * step


def hand_script(scene, cfg: SceneConfig) -> list[Waypoint]:
    """The demonstrator's waypoints for ``scene.task`` (from the scene's start configuration)."""
    task = scene.task
    n = get_task(task).episode_length
    if task in ("push-straight", "push-direction-change"):
        return push_script(scene, cfg, n)
    if task == "push-straight-grasped":
        return _grasped_push_script(scene, cfg, n)
    if task == "stack":
        return _stack_script(scene, cfg, n)
    if task == "stack-simple":
        return _stack_simple_script(scene, cfg, n)
    if task == "pour":
        return _pour_script(scene, cfg, n)
    raise ValueError(f"no demonstration for task {task!r}")


def push_script(scene, cfg: SceneConfig, n: int, path: list[np.ndarray] | None = None) -> list[Waypoint]:
    """Push along ``path`` ([start, goal] or [start, turn, goal]; default: the task's)."""
    geo = tk.block_geometry(cfg.block)
    if path is None:
        path = tk.push_path(scene.task, scene.start_xy["block"], scene.start_xy["ring"])
    c = geo.half_width + FINGER_R + 0.002  # grip point to block centre at contact
    pinch = MIN_APERTURE + 0.005
    if len(path) == 2:
        o, g = path
        u = _unit(g - o)
        y = pusher_yaw(u)
        return [
            _wp(0, o - u * (c + 0.06), HOVER_Z, y, pinch),
            _wp(4, o - u * (c + 0.04), PUSH_Z, y, pinch),
            _wp(7, o - u * c, PUSH_Z, y, pinch),
            _wp(24, g - u * c, PUSH_Z, y, pinch),
            _wp(26, g - u * (c + 0.04), PUSH_Z, y, pinch),
            _wp(n, g - u * (c + 0.04), HOVER_Z, y, pinch),
        ]
    o, k, g = path
    u1, u2 = _unit(k - o), _unit(g - k)
    y1, y2 = pusher_yaw(u1), pusher_yaw(u2)
    y2 = y1 + (y2 - y1 + math.pi) % (2 * math.pi) - math.pi  # turn the short way
    return [
        _wp(0, o - u1 * (c + 0.05), 0.1, y1, pinch),
        _wp(3, o - u1 * (c + 0.03), PUSH_Z, y1, pinch),
        _wp(5, o - u1 * c, PUSH_Z, y1, pinch),
        _wp(13, k - u1 * c, PUSH_Z, y1, pinch),
        _wp(14, k - u1 * (c + 0.03), PUSH_Z, y1, pinch),
        _wp(16, k - u1 * (c + 0.03), 0.1, y1, pinch),
        _wp(19, k - u2 * (c + 0.03), 0.1, y2, pinch),
        _wp(21, k - u2 * (c + 0.03), PUSH_Z, y2, pinch),
        _wp(23, k - u2 * c, PUSH_Z, y2, pinch),
        _wp(28, g - u2 * c, PUSH_Z, y2, pinch),
        _wp(n, g - u2 * (c + 0.04), 0.05, y2, pinch),
    ]


def _block_sides(cfg: SceneConfig) -> int:
    return 8 if cfg.block == "octagon" else 4


def _grip_z(geo: obj.Geometry) -> float:
    return min(0.013, geo.height / 2)


def _grasped_push_script(scene, cfg: SceneConfig, n: int) -> list[Waypoint]:
    geo = tk.block_geometry(cfg.block)
    o, g = tk.push_path(scene.task, scene.start_xy["block"], scene.start_xy["ring"])
    u = _unit(g - o)
    # Pinch across the push line: opening the fingers at the goal moves them sideways, not
    # into the ring just ahead of the block.
    y = pinch_yaw(scene.start_yaw.get("block", 0.0), math.atan2(u[1], u[0]) + math.pi / 2, _block_sides(cfg))
    z = _grip_z(geo)
    return [
        _wp(0, o, HOVER_Z, y, MAX_APERTURE),
        _wp(5, o, z, y, MAX_APERTURE),
        _wp(8, o, z, y, MIN_APERTURE),
        _wp(10, o, z, y, MIN_APERTURE),
        _wp(25, g, z, y, MIN_APERTURE),
        _wp(27, g, z, y, MAX_APERTURE),
        _wp(n, g, HOVER_Z, y, MAX_APERTURE),
    ]


def _stack_script(scene, cfg: SceneConfig, n: int) -> list[Waypoint]:
    geo = tk.block_geometry(cfg.block)
    o, r = scene.start_xy["block"], scene.start_xy["ring"]
    y = pinch_yaw(scene.start_yaw.get("block", 0.0), 0.0, _block_sides(cfg))
    z = _grip_z(geo)
    lift = obj.RING.height + z + 0.05
    place = obj.RING.height + z + 0.003
    return [
        _wp(0, o, 0.15, y, MAX_APERTURE),
        _wp(5, o, z, y, MAX_APERTURE),
        _wp(8, o, z, y, MIN_APERTURE),
        _wp(10, o, z, y, MIN_APERTURE),
        _wp(13, o, lift, y, MIN_APERTURE),
        _wp(19, r, lift, y, MIN_APERTURE),
        _wp(22, r, place, y, MIN_APERTURE),
        _wp(23, r, place, y, MIN_APERTURE),
        _wp(25, r, place, y, MAX_APERTURE),
        _wp(27, r, place + 0.05, y, MAX_APERTURE),
        _wp(n, r, 0.15, y, MAX_APERTURE),
    ]


STACK_SIMPLE_HELD_Z = 0.05  # demo: bottom of the held block above the table at reset


def _stack_simple_script(scene, cfg: SceneConfig, n: int) -> list[Waypoint]:
    geo = tk.block_geometry(cfg.block)
    o, r = scene.start_xy["block"], scene.start_xy["ring"]
    y = pinch_yaw(scene.start_yaw.get("block", 0.0), 0.0, _block_sides(cfg))
    z = _grip_z(geo)
    held = 2 * geo.half_width + 2 * FINGER_R - 0.001
    z0 = STACK_SIMPLE_HELD_Z + z
    lift = obj.RING.height + z + 0.05
    place = obj.RING.height + z + 0.003
    return [
        _wp(0, o, z0, y, held),
        _wp(2, o, z0, y, MIN_APERTURE),
        _wp(4, o, lift, y, MIN_APERTURE),
        _wp(12, r, lift, y, MIN_APERTURE),
        _wp(16, r, place, y, MIN_APERTURE),
        _wp(17, r, place, y, MIN_APERTURE),
        _wp(19, r, place, y, MAX_APERTURE),
        _wp(22, r, place + 0.05, y, MAX_APERTURE),
        _wp(n, r, 0.15, y, MAX_APERTURE),
    ]


POUR_TILT = 2.1
POUR_CLEARANCE = 0.015  # can bottom above the mug's rim while carried over it (m)
POUR_OFFSET_Y = 0.05  # grip point over the mug centre, on the side away from where the mouth turns (m)


def _pour_script(scene, cfg: SceneConfig, n: int) -> list[Waypoint]:
    geo = obj.CAN_GEOMETRY[cfg.can]
    c, m = scene.start_xy["can"], scene.start_xy["mug"]
    held = 2 * geo.radius + 2 * FINGER_R - 0.001
    z0 = geo.height - 0.03
    over = m + np.array([0.0, POUR_OFFSET_Y])
    zp = obj.MUG.height + z0 + POUR_CLEARANCE  # the can's bottom passes above the mug's rim
    return [
        _wp(0, c, z0, 0.0, held),
        _wp(1, c, z0, 0.0, held - 0.01),
        _wp(5, c, zp + 0.03, 0.0, held - 0.01),
        _wp(9, over, zp, 0.0, held - 0.01, tilt=0.3),
        _wp(13, over, zp, 0.0, held - 0.01, tilt=POUR_TILT),
        _wp(n, over, zp, 0.0, held - 0.01, tilt=POUR_TILT),
    ]


# --- robot reference policy ------------------------------------------------------------------
ROBOT_FINGER_REACH = 0.065  # grasp target to the leading finger's outer face (open gripper)
ROBOT_CLOSED_REACH = 0.012  # grasp target to the closed fingers' outer face (robot_gripper="closed")


def robot_push_action(ee: np.ndarray, ee_yaw: float, block: np.ndarray, goal: np.ndarray,
                      half_width: float, max_t: float, max_r: float, reach: float = ROBOT_FINGER_REACH) -> np.ndarray:
    """Closed-loop scripted push (uses ground truth): one finger leads along the push line
    (``reach``: grasp target to the pushing face; :data:`ROBOT_CLOSED_REACH` for closed fingers).

    Aims a point slightly ahead of the contact point on the block-goal line, so small
    lateral errors are corrected as it goes; stops within 3 mm of the goal.
    """
    d = goal[:2] - block[:2]
    dist = float(np.linalg.norm(d))
    a = np.zeros(4)
    if dist < 0.003:
        return a
    u = d / dist
    contact = block[:2] - u * (half_width + reach)
    rel = ee[:2] - contact
    along = float(rel @ u)
    lateral = rel - along * u
    lined_up = np.linalg.norm(lateral) <= 0.015 and along <= 0.02 and ee[2] < 0.025
    if lined_up:  # push: aim a little beyond the contact point
        tgt = contact + u * min(0.012, 0.7 * dist)
        z = 0.012
    else:  # go (over the top if far) to a point behind the block, then down
        tgt = contact - u * 0.03
        z = 0.012 if np.linalg.norm(ee[:2] - tgt) < 0.02 else 0.06
    a[:2] = np.clip(tgt - ee[:2], -max_t, max_t)
    a[2] = np.clip(z - ee[2], -max_t, max_t)
    want = math.atan2(u[1], u[0]) + math.pi / 2  # finger axis along u; either finger may lead
    a[3] = np.clip((want - ee_yaw + math.pi / 2) % math.pi - math.pi / 2, -max_r, max_r)
    return a
