"""The success checks: what a person watching the episode would say, judged from its whole history.

Each check is one sentence (the sim README, "Success checks") made into clauses with tolerances;
a :class:`Verdict` says which clauses failed, in words, with the figures they read.

* **push** (push-straight, push-direction-change): the block moved by contact while resting on
  the table, the hand or gripper never closed on it, it was pushed from behind on each leg of
  its path (after a turn, from a second side), and at the end it is at the goal, upright, let go
  and at rest, the ring where it was.
* **push-straight-grasped**: the block slid along the line without leaving the table (the
  demonstrator holds it; the robot, its gripper kept closed, pushes it: the paper), and at the
  end it is at the goal, let go and at rest, the ring where it was.
* **stack, stack-simple**: the block was placed, not dropped (held until its bottom is within
  :data:`RELEASE_HEIGHT` of the ring's top), and it rests flat on the ring's top surface,
  supported by the ring, let go and at rest; the ring stayed where it was, flat.
* **pour**: the can was tilted to pour, and nearly every sphere (:data:`POUR_SHARE`) left it and
  rests in the mug, which stayed upright where it stood; none counts in a mug that has tipped;
  the can is still held at the end (poured from, not dropped).

:class:`History` is fed with the poses and contacts every :data:`SAMPLE_EVERY` physics sub-steps
(``SimNode._observe``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.sim import objects as obj

# -- push ----------------------------------------------------------------------------------------
PUSH_TOLERANCE = 0.01  # m: at the goal (the paper: within 1 cm of the target)
PATH_CORRIDOR = 0.03  # m: the block's centre stays this close to the demonstrated path
CORNER_TOLERANCE = 0.02  # m: the block passes this close to each turning point, in order
# m: the block's centre never rises more than this above where it rested at the start. "Resting
# on the table": the demonstrator's pushes raise it at most 0.1 mm (a block rocking on an edge
# rises ~1.3 mm at 3 deg); a block carried in a pinch 3.3-4.5 mm high passed the old 5 mm bound.
LIFT_TOLERANCE = 0.0015
UPRIGHT_COS = 0.97  # a pushed block ends on its base: tilt under 14 deg
BEHIND_COS = math.cos(math.radians(50))  # a contact "from behind": within 50 deg of the leg's trailing side
REST_SPEED_BLOCK = 0.02  # m/s: slower than this the block is at rest
# -- stack ---------------------------------------------------------------------------------------
RELEASE_HEIGHT = 0.01  # m: the block's bottom above the ring's top when it was let go (placed, not dropped)
LEVEL_TOLERANCE = 0.004  # m: the resting block's bottom within this of the ring's top surface
FLAT_COS = math.cos(math.radians(5))  # resting flat: tilt under 5 deg (a block wedged at 11.7 deg passed the old 14)
SUPPORT_RADIUS = obj.RING.half_width  # m: the block's centre over the ring's top (across flats / 2)
RING_MOVE_TOLERANCE = 0.015  # m: the ring (target, not pushed) stays this close to its start
RING_FLAT_COS = 0.97
# -- pour ----------------------------------------------------------------------------------------
POUR_MIN_TILT = 1.2  # rad: the can's axis leaned at least this far from vertical
# Nearly every sphere: 10 of 12. The demonstrator pours 11 or 12 of 12 on every seed and variation
# (bench/sim.py --checks); one or two may bounce out; "more than half" let 5 of 12 spill.
POUR_SHARE = 10 / 12
REST_SPEED = 0.05  # m/s: a sphere faster than this is still moving, not "in the mug"
MUG_MOVE_TOLERANCE = 0.015  # m: the mug stays this close to where it stood
MUG_UPRIGHT_COS = math.cos(math.radians(10))  # the mug stands: tilt under 10 deg, always
SAMPLE_EVERY = 8  # physics sub-steps between History samples


@dataclass(frozen=True)
class Verdict:
    """A check's answer: ``success``, the clauses that ``failed`` (in words), the ``figures`` read."""

    success: bool
    failed: tuple[str, ...] = ()
    figures: dict[str, float] = field(default_factory=dict)

    def __bool__(self) -> bool:
        return self.success

    @classmethod
    def of(cls, clauses: list[tuple[bool, str]], figures: dict[str, float]) -> "Verdict":
        failed = tuple(text for ok, text in clauses if not ok)
        return cls(not failed, failed, {k: float(v) for k, v in figures.items()})


def _polyline_distance(pt: np.ndarray, path: list[np.ndarray]) -> float:
    best = np.inf
    for a, b in zip(path[:-1], path[1:]):
        ab = b - a
        t = float(np.clip((pt - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(pt - (a + t * ab))))
    return best


def _tilt_deg(up_z: float) -> float:
    return math.degrees(math.acos(float(np.clip(up_z, -1.0, 1.0))))


class History:
    """What the checks need from the whole episode, not only its last instant.

    ``observe`` is called with the current poses and contacts during the physics; the fields are
    the figures the checks (and their tests) read.
    """

    def __init__(self, task: str, path: list[np.ndarray] | None, ring_xy: np.ndarray | None,
                 mug_xy: np.ndarray | None = None) -> None:
        self.task = task
        self.path = None if path is None else [np.asarray(q, float)[:2] for q in path]
        self.legs = [] if self.path is None else [(b - a) / max(float(np.linalg.norm(b - a)), 1e-12)
                                                  for a, b in zip(self.path[:-1], self.path[1:])]
        self.ring_start = None if ring_xy is None else np.asarray(ring_xy, float)[:2].copy()
        self.mug_start = None if mug_xy is None else np.asarray(mug_xy, float)[:2].copy()
        self.next_corner = 1  # index into path of the next turning point to pass
        self.corner_closest = [np.inf] * (0 if path is None else max(len(path) - 2, 0))
        self.corners_missed = False  # reached the goal before passing every turning point
        self.max_path_distance = 0.0
        self.rest_z: float | None = None  # the block's centre height at the first sample
        self.max_lift = 0.0  # the block's centre above rest_z (m)
        self.ever_held = False  # the hand or gripper closed on the block at some sample
        self.pushed_from_behind = [False] * len(self.legs)  # per leg of the path
        self.release_height: float | None = None  # block bottom above the ring top at the last held sample
        self.release_xy_offset: float | None = None  # ... and its centre's distance from the ring's centre
        self.max_ring_move = 0.0
        self.ring_tipped = False
        self.max_mug_move = 0.0
        self.max_mug_tilt_deg = 0.0
        self.max_can_tilt = 0.0

    @property
    def leg(self) -> int:
        """The leg of the path the block is on: the number of turning points passed."""
        return min(self.next_corner - 1, max(len(self.legs) - 1, 0))

    def observe(self, block_pos: np.ndarray | None = None, block_h: float = 0.0, ring_pos: np.ndarray | None = None,
                ring_up: np.ndarray | None = None, can_up: np.ndarray | None = None, *, block_held: bool = False,
                contacts: np.ndarray | None = None, mug_pos: np.ndarray | None = None,
                mug_up: np.ndarray | None = None) -> None:
        """One sample. ``contacts``: (K, 3) points where the hand or gripper touches the block."""
        if block_pos is not None:
            block_pos = np.asarray(block_pos, float)
            if self.rest_z is None:
                self.rest_z = float(block_pos[2])
            self.max_lift = max(self.max_lift, float(block_pos[2]) - self.rest_z)
            self.ever_held |= bool(block_held)
            if block_held and ring_pos is not None:
                self.release_height = float(block_pos[2] - block_h / 2 - obj.RING.height)
                self.release_xy_offset = float(np.linalg.norm(block_pos[:2] - np.asarray(ring_pos)[:2]))
            if self.path is not None:
                self._observe_path(block_pos, contacts)
        if ring_pos is not None and self.ring_start is not None:
            self.max_ring_move = max(self.max_ring_move, float(np.linalg.norm(np.asarray(ring_pos)[:2] - self.ring_start)))
        if ring_up is not None and float(ring_up[2]) < RING_FLAT_COS:
            self.ring_tipped = True
        if mug_pos is not None and self.mug_start is not None:
            self.max_mug_move = max(self.max_mug_move, float(np.linalg.norm(np.asarray(mug_pos)[:2] - self.mug_start)))
        if mug_up is not None:
            self.max_mug_tilt_deg = max(self.max_mug_tilt_deg, _tilt_deg(mug_up[2]))
        if can_up is not None:
            self.max_can_tilt = max(self.max_can_tilt, float(np.arccos(np.clip(can_up[2], -1.0, 1.0))))

    def _observe_path(self, block_pos: np.ndarray, contacts: np.ndarray | None) -> None:
        xy = block_pos[:2]
        self.max_path_distance = max(self.max_path_distance, _polyline_distance(xy, self.path))
        n_corners = len(self.path) - 2
        for k in range(1, n_corners + 1):
            d = float(np.linalg.norm(xy - self.path[k]))
            self.corner_closest[k - 1] = min(self.corner_closest[k - 1], d)
            if k == self.next_corner and d <= CORNER_TOLERANCE:
                self.next_corner += 1
        if self.next_corner <= n_corners and np.linalg.norm(xy - self.path[-1]) <= PUSH_TOLERANCE:
            self.corners_missed = True
        if contacts is not None and len(contacts) and self.legs:
            off = np.asarray(contacts, float)[:, :2] - xy
            off /= np.maximum(np.linalg.norm(off, axis=1, keepdims=True), 1e-9)
            if np.any(off @ -self.legs[self.leg] >= BEHIND_COS):
                self.pushed_from_behind[self.leg] = True

    @property
    def corners_passed(self) -> bool:
        return self.path is not None and self.next_corner == len(self.path) - 1 and not self.corners_missed

    @property
    def ring_stayed(self) -> bool:
        return self.max_ring_move <= RING_MOVE_TOLERANCE and not self.ring_tipped

    @property
    def mug_stayed(self) -> bool:
        return self.max_mug_move <= MUG_MOVE_TOLERANCE and self.max_mug_tilt_deg <= math.degrees(math.acos(MUG_UPRIGHT_COS))


def push_verdict(task: str, block_pos: np.ndarray, block_up: np.ndarray, block_speed: float, block_held: bool,
                 goal_xy: np.ndarray, history: History) -> Verdict:
    """The push check of ``task`` (module docstring) on the episode's end state and ``history``."""
    h = history
    miss = float(np.linalg.norm(np.asarray(block_pos)[:2] - np.asarray(goal_xy)[:2]))
    grasped_task = task == "push-straight-grasped"
    clauses = [
        (miss <= PUSH_TOLERANCE, f"the block ends {100 * miss:.1f} cm from the goal (at most {100 * PUSH_TOLERANCE:g})"),
        (h.corners_passed, "the block did not pass the turning point before the goal"),
        (h.max_path_distance <= PATH_CORRIDOR, f"the block strayed {100 * h.max_path_distance:.1f} cm from the path "
                                               f"(at most {100 * PATH_CORRIDOR:g})"),
        (h.max_lift <= LIFT_TOLERANCE, f"the block left the table: {1000 * h.max_lift:.1f} mm up (at most {1000 * LIFT_TOLERANCE:g})"),
        (float(block_up[2]) >= UPRIGHT_COS, f"the block ends tilted {_tilt_deg(block_up[2]):.0f} deg"),
        (not block_held, "the block is still held at the end"),
        (block_speed < REST_SPEED_BLOCK, f"the block is still moving at the end ({100 * block_speed:.1f} cm/s)"),
        (h.ring_stayed, f"the ring moved {100 * h.max_ring_move:.1f} cm or tipped"),
    ]
    if not grasped_task:
        clauses += [
            (not h.ever_held, "the hand or gripper closed on the block (a push never grasps)"),
            (all(h.pushed_from_behind), "the block was not pushed from behind on every leg "
                                        f"(legs pushed: {[bool(b) for b in h.pushed_from_behind]})"),
        ]
    return Verdict.of(clauses, {"goal_miss_m": miss, "max_path_distance_m": h.max_path_distance, "max_lift_m": h.max_lift,
                                "ring_move_m": h.max_ring_move, "ever_held": h.ever_held,
                                "legs_pushed_from_behind": sum(h.pushed_from_behind)})


def stack_verdict(block_pos: np.ndarray, block_up: np.ndarray, block_h: float, ring_pos: np.ndarray, block_speed: float,
                  touched: bool, on_ring: bool, history: History) -> Verdict:
    """The stack check (module docstring). ``touched``: the hand or gripper touches the block at
    the end; ``on_ring``: the block and the ring are in contact at the end."""
    h = history
    offset = float(np.linalg.norm(np.asarray(block_pos)[:2] - np.asarray(ring_pos)[:2]))
    level = float(block_pos[2] - block_h / 2 - obj.RING.height)
    tilt = _tilt_deg(block_up[2])
    released = h.release_height if h.release_height is not None else np.inf
    clauses = [
        (h.ever_held, "the block was never picked up"),
        (released <= RELEASE_HEIGHT, "dropped, not placed: let go "
                                     + (f"{100 * released:.1f} cm above the ring (at most {100 * RELEASE_HEIGHT:g})"
                                        if np.isfinite(released) else "never")),
        (abs(level) <= LEVEL_TOLERANCE, f"the block's bottom ends {1000 * level:.0f} mm from the ring's top"),
        (float(block_up[2]) >= FLAT_COS, f"the block ends tilted {tilt:.1f} deg (at most {math.degrees(math.acos(FLAT_COS)):.0f})"),
        (offset <= SUPPORT_RADIUS and on_ring, f"the block is not supported by the ring (centre {100 * offset:.1f} cm off)"),
        (not touched, "the hand or gripper still touches the block"),
        (block_speed < REST_SPEED_BLOCK, f"the block is still moving ({100 * block_speed:.1f} cm/s)"),
        (h.ring_stayed, f"the ring moved {100 * h.max_ring_move:.1f} cm or tipped"),
    ]
    return Verdict.of(clauses, {"release_height_m": released if np.isfinite(released) else -1.0, "level_m": level,
                                "tilt_deg": tilt, "offset_m": offset, "ring_move_m": h.max_ring_move})


def spheres_in_container(sphere_pos: np.ndarray, pos: np.ndarray, quat: np.ndarray, geometry: obj.Geometry,
                         upright_cos: float = -1.0) -> np.ndarray:
    """Boolean mask: which spheres (N,3) lie inside the container's cavity; none where its axis
    leans further from vertical than ``acos(upright_cos)`` (a lying mug holds nothing)."""
    from services.sim.quiet import import_pybullet

    p = import_pybullet()

    R = np.asarray(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
    pts = np.atleast_2d(sphere_pos)
    if R[2, 2] < upright_cos:
        return np.zeros(len(pts), bool)
    local = (pts - pos) @ R  # into the container's frame (centre of the cup)
    radial = np.linalg.norm(local[:, :2], axis=1)
    z = local[:, 2] + geometry.height / 2  # above the bottom face
    return (radial <= geometry.radius - obj.WALL) & (z >= 0.0) & (z <= geometry.height + obj.SPHERE_RADIUS)


def poured(in_mug: np.ndarray, in_can: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Spheres that count as poured: out of the can, inside the mug and at rest."""
    return np.asarray(in_mug, bool) & ~np.asarray(in_can, bool) & (np.asarray(speed, float) < REST_SPEED)


def pour_verdict(poured_mask: np.ndarray, history: History, can_held: bool = True) -> Verdict:
    """The pour check (module docstring) on the spheres that count (:func:`poured`); ``can_held``:
    the hand or gripper still holds the can at the end."""
    h = history
    n, k = len(poured_mask), int(np.sum(poured_mask))
    clauses = [
        (h.max_can_tilt >= POUR_MIN_TILT, f"the can was tilted only {math.degrees(h.max_can_tilt):.0f} deg "
                                          f"(pouring needs {math.degrees(POUR_MIN_TILT):.0f})"),
        (n > 0 and k / n >= POUR_SHARE - 1e-9, f"{k} of {n} spheres rest in the mug (at least {math.ceil(POUR_SHARE * n - 1e-9)})"),
        (h.mug_stayed, f"the mug moved {100 * h.max_mug_move:.1f} cm or tipped {h.max_mug_tilt_deg:.0f} deg"),
        (can_held, "the can was let go (dropped, not poured from)"),
    ]
    return Verdict.of(clauses, {"poured": k, "spheres": n, "can_tilt_deg": math.degrees(h.max_can_tilt),
                                "mug_move_m": h.max_mug_move, "mug_tilt_deg": h.max_mug_tilt_deg})
