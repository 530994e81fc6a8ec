"""The physical side of each task: nominal layout, goals and success checks.

Learning settings (episode length, action space, limits) live in
:mod:`common.tasks`; this module adds where things stand on the table and what counts
as success. Positions are table-frame xy (metres) of an object's bottom-face centre.

Goals, all relative to the (perturbed) objects so that they move with the scene:

* push-straight, push-straight-grasped: the block ends on the line from its start to
  the ring, :data:`PUSH_STOP` from the ring's centre.
* push-direction-change: the block first moves along +x until level with the ring,
  then along -y, ending :data:`PUSH_STOP` on the ring's +y side (a 90 degree turn).
* stack, stack-simple: the block rests on the ring and is released.
* pour: more than half of the spheres end up inside the mug.

A check judges how the task was done, not only where things end: the node feeds a
:class:`History` with the objects' poses during the episode's physics (every
:data:`SAMPLE_EVERY` sub-steps), and the checks read it:

* push tasks: the block slid along the demonstrated path (never more than
  :data:`PATH_CORRIDOR` from it, never lifted off the table, upright at the end), passed
  each turning point within :data:`CORNER_TOLERANCE` in order before reaching the goal,
  and the ring stayed where it was (:data:`RING_MOVE_TOLERANCE`);
* stack tasks: additionally the ring stayed where it was and flat;
* pour: only spheres that have left the can and rest in the mug count, and the can
  must have been tilted at least :data:`POUR_MIN_TILT` during the episode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.tasks import ActionSpace, TaskSettings, get_task
from services.sim import objects as obj

PUSH_TOLERANCE = 0.01  # paper: within 1 cm of the target
PUSH_STOP = 0.095  # block centre to ring centre at the goal (block just short of the ring)
POUR_FRACTION = 0.5
POUR_MIN_TILT = 1.2  # rad: the can's axis must have leaned at least this far from vertical
REST_SPEED = 0.05  # m/s: a sphere faster than this is still moving, not "in the mug"
PATH_CORRIDOR = 0.03  # m: the pushed block's centre stays this close to the demonstrated path
CORNER_TOLERANCE = 0.02  # m: the block passes this close to each turning point, in order
LIFT_TOLERANCE = 0.005  # m: a pushed block's bottom never rises more than this off the table
RING_MOVE_TOLERANCE = 0.015  # m: the ring (target, not pushed) stays this close to its start
SAMPLE_EVERY = 8  # physics sub-steps between History samples
TILT_RANGE = (-0.3, 2.4)  # pour: tilt limits of the held can (rad)
_HALF_PI = 1.5707963267948966


@dataclass(frozen=True)
class Layout:
    """Nominal scene of a task before seeded perturbation."""

    objects: dict[str, tuple[float, float]]  # role -> xy; roles: block, ring, can, mug
    ee: tuple[float, float, float]  # robot end-effector start (table frame)
    ee_mode: str  # "down" (push/stack) or "side" (pour), see services.sim.robot
    held: str | None = None  # role already in the gripper/hand at reset
    gripper_open: bool = True  # robot gripper state at reset (push tasks keep it)
    ee_angle: float = 0.0  # start yaw ("down") or tilt ("side") of the end effector


LAYOUTS: dict[str, Layout] = {
    "push-straight": Layout({"block": (-0.1, 0.0), "ring": (0.15, 0.0)}, (-0.22, 0.0, 0.12), "down",
                            ee_angle=_HALF_PI),
    "push-straight-grasped": Layout({"block": (-0.1, 0.0), "ring": (0.15, 0.0)}, (-0.22, 0.0, 0.12), "down",
                                    gripper_open=False, ee_angle=_HALF_PI),
    "push-direction-change": Layout({"block": (-0.1, 0.08), "ring": (0.05, -0.1)}, (-0.22, 0.05, 0.12), "down",
                                    ee_angle=_HALF_PI),
    "stack": Layout({"block": (-0.08, 0.08), "ring": (0.08, -0.06)}, (-0.2, 0.0, 0.15), "down"),
    "stack-simple": Layout({"block": (-0.08, 0.08), "ring": (0.08, -0.06)}, (-0.08, 0.08, 0.09), "down",
                           held="block", gripper_open=False),
    "pour": Layout({"can": (-0.06, 0.1), "mug": (0.03, -0.08)}, (-0.06, 0.1, 0.075), "side", held="can",
                   gripper_open=False),
}


def settings(task: str) -> TaskSettings:
    """common.tasks settings of ``task`` (ValueError listing known tasks otherwise)."""
    s = get_task(task)
    if task not in LAYOUTS:  # a task added to common.tasks without a scene
        raise ValueError(f"task {task!r} has no simulated scene; simulated: {', '.join(LAYOUTS)}")
    return s


def push_path(task: str, block_xy: np.ndarray, ring_xy: np.ndarray) -> list[np.ndarray]:
    """The block's path for a push task: [start, (corner,) goal]."""
    block_xy, ring_xy = np.asarray(block_xy, float)[:2], np.asarray(ring_xy, float)[:2]
    if task == "push-direction-change":
        corner = np.array([ring_xy[0], block_xy[1]])
        return [block_xy, corner, ring_xy + np.array([0.0, PUSH_STOP])]
    d = block_xy - ring_xy
    return [block_xy, ring_xy + d / np.linalg.norm(d) * PUSH_STOP]


def is_push(task: str) -> bool:
    return get_task(task).action_space is ActionSpace.PUSH


def block_geometry(block: str) -> obj.Geometry:
    return obj.BLOCK_GEOMETRY[block]


def _polyline_distance(pt: np.ndarray, path: list[np.ndarray]) -> float:
    best = np.inf
    for a, b in zip(path[:-1], path[1:]):
        ab = b - a
        t = float(np.clip((pt - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(pt - (a + t * ab))))
    return best


class History:
    """What the success checks need from the whole episode, not only its last instant.

    ``observe`` is called with the current poses during the physics; the fields are the
    figures the checks (and their tests) read.
    """

    def __init__(self, task: str, path: list[np.ndarray] | None, ring_xy: np.ndarray | None) -> None:
        self.task = task
        self.path = None if path is None else [np.asarray(q, float)[:2] for q in path]
        self.ring_start = None if ring_xy is None else np.asarray(ring_xy, float)[:2].copy()
        self.next_corner = 1  # index into path of the next turning point to pass
        self.corner_closest = [np.inf] * (0 if path is None else max(len(path) - 2, 0))
        self.corners_missed = False  # reached the goal before passing every turning point
        self.max_path_distance = 0.0
        self.max_lift = 0.0  # block bottom above the table (push tasks)
        self.max_ring_move = 0.0
        self.ring_tipped = False
        self.max_can_tilt = 0.0

    def observe(self, block_pos: np.ndarray | None = None, block_h: float = 0.0, ring_pos: np.ndarray | None = None,
                ring_up: np.ndarray | None = None, can_up: np.ndarray | None = None) -> None:
        if block_pos is not None and self.path is not None:
            xy = np.asarray(block_pos, float)[:2]
            self.max_path_distance = max(self.max_path_distance, _polyline_distance(xy, self.path))
            self.max_lift = max(self.max_lift, float(block_pos[2]) - block_h / 2)
            n_corners = len(self.path) - 2
            for k in range(1, n_corners + 1):
                d = float(np.linalg.norm(xy - self.path[k]))
                self.corner_closest[k - 1] = min(self.corner_closest[k - 1], d)
                if k == self.next_corner and d <= CORNER_TOLERANCE:
                    self.next_corner += 1
            if self.next_corner <= n_corners and np.linalg.norm(xy - self.path[-1]) <= PUSH_TOLERANCE:
                self.corners_missed = True
        if ring_pos is not None and self.ring_start is not None:
            self.max_ring_move = max(self.max_ring_move, float(np.linalg.norm(np.asarray(ring_pos)[:2] - self.ring_start)))
        if ring_up is not None and float(ring_up[2]) < 0.97:
            self.ring_tipped = True
        if can_up is not None:
            self.max_can_tilt = max(self.max_can_tilt, float(np.arccos(np.clip(can_up[2], -1.0, 1.0))))

    @property
    def corners_passed(self) -> bool:
        return self.path is not None and self.next_corner == len(self.path) - 1 and not self.corners_missed

    @property
    def ring_stayed(self) -> bool:
        return self.max_ring_move <= RING_MOVE_TOLERANCE and not self.ring_tipped


def push_success(block_pos: np.ndarray, goal_xy: np.ndarray, history: History | None = None,
                 block_up: np.ndarray | None = None) -> bool:
    """Block at the goal, having slid along the demonstrated path (see the module docstring).

    Without ``history`` only the final position is judged (the old, foolable check; kept
    for unit tests of the geometry).
    """
    at_goal = bool(np.linalg.norm(np.asarray(block_pos)[:2] - goal_xy) <= PUSH_TOLERANCE)
    if history is None:
        return at_goal
    upright = block_up is None or float(block_up[2]) >= 0.97
    return bool(at_goal and upright and history.corners_passed and history.max_path_distance <= PATH_CORRIDOR
                and history.max_lift <= LIFT_TOLERANCE and history.ring_stayed)


def stack_success(block_pos: np.ndarray, block_up: np.ndarray, block_h: float, ring_pos: np.ndarray,
                  block_speed: float, touched: bool, ring_stayed: bool = True) -> bool:
    """Block resting on top of the ring, upright, at rest and released (nothing holds it);
    the ring stayed where it was and flat (``History.ring_stayed``)."""
    if not ring_stayed:
        return False
    on_top = np.linalg.norm(block_pos[:2] - ring_pos[:2]) <= obj.RING_HOLE
    bottom = block_pos[2] - block_h / 2
    level = abs(bottom - obj.RING.height) <= 0.006
    upright = float(block_up[2]) >= 0.97
    return bool(on_top and level and upright and block_speed < 0.02 and not touched)


def spheres_in_container(sphere_pos: np.ndarray, mug_pos: np.ndarray, mug_quat: np.ndarray,
                         geometry: obj.Geometry = obj.MUG) -> np.ndarray:
    """Boolean mask: which spheres (N,3) lie inside the (upright) mug's cavity."""
    import pybullet as p

    R = np.asarray(p.getMatrixFromQuaternion(mug_quat)).reshape(3, 3)
    local = (np.atleast_2d(sphere_pos) - mug_pos) @ R  # into the mug frame (centre of the cup)
    radial = np.linalg.norm(local[:, :2], axis=1)
    z = local[:, 2] + geometry.height / 2  # above the mug's bottom face
    return (radial <= geometry.radius - obj.WALL) & (z >= 0.0) & (z <= geometry.height + obj.SPHERE_RADIUS)


def poured(in_mug: np.ndarray, in_can: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Spheres that count as poured: out of the can, inside the mug and at rest."""
    return np.asarray(in_mug, bool) & ~np.asarray(in_can, bool) & (np.asarray(speed, float) < REST_SPEED)


def pour_success(poured_mask: np.ndarray, max_can_tilt: float = np.pi) -> bool:
    """More than :data:`POUR_FRACTION` of the spheres poured, by a can tilted at least :data:`POUR_MIN_TILT`."""
    return bool(np.mean(poured_mask) > POUR_FRACTION and max_can_tilt >= POUR_MIN_TILT)
