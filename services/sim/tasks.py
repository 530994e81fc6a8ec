"""The physical side of each task: nominal layout and goals.

Learning settings (episode length, action space, limits) live in
:mod:`common.tasks`; this module adds where things stand on the table and where things
should end. Positions are table-frame xy (metres) of an object's bottom-face centre.

Goals, all relative to the (perturbed) objects so that they move with the scene:

* push-straight, push-straight-grasped: the block ends on the line from its start to
  the ring, :data:`PUSH_STOP` from the ring's centre.
* push-direction-change: the block first moves along +x until level with the ring,
  then along -y, ending :data:`PUSH_STOP` on the ring's +y side (a 90 degree turn).
* stack, stack-simple: the block rests on the ring's top and is let go.
* pour: nearly every sphere ends up in the mug.

The success checks (how the task was done, not only where things end) are
:mod:`services.sim.checks`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.tasks import ActionSpace, TaskSettings, get_task
from services.sim import objects as obj

PUSH_STOP = 0.095  # block centre to ring centre at the goal (block just short of the ring)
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
