"""The paper's tasks and their settings, shared by the simulator and the controller.

Values follow the appendix of "Graph-Structured Visual Imitation" (CoRL 2019):
action space, 0.4 s time steps, episode lengths, edge weights, rollouts per update
and controller gains. The simulator adds the physical scene on top
(``services/sim/tasks.py``); the controller reads the learning settings.

The appendix's "controller gains" (XYZ 0.001, rotation 0.02) are read here as the
per-dimension variance of the initial linear-Gaussian policy (GPS's ``init_var``):
standard deviations of about 3.2 cm per step in translation and 0.14 rad in rotation.
That translation spread is wider than the simulator's 3 cm step limit (``max_translation``):
most exploratory actions would be clamped and the dynamics fitted to actions never applied.
:meth:`TaskSettings.exploration_var` therefore caps each variance at (limit / 2)², so about
95 % of first-iteration actions stay inside the limits - a named departure from the appendix.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum


class ActionSpace(str, Enum):
    """What the 4th action dimension means; the first three are always end-effector Δxyz (m)."""

    PUSH = "xyz+yaw"  # rotation about the vertical axis
    STACK = "xyz+gripper"  # gripper command in [0 closed, 1 open]
    POUR = "xyz+tilt"  # rotation that tilts the held can


@dataclass(frozen=True)
class EdgeWeights:
    """Tied edge weights of the cost, one per edge type."""

    hand: float = 1.0
    object: float = 1.0
    point: float = 0.0


@dataclass(frozen=True)
class TaskSettings:
    name: str
    action_space: ActionSpace
    episode_length: int
    rollouts_per_update: int
    edge_weights: EdgeWeights
    # Initial policy variance per action dimension (see module docstring).
    controller_gains: tuple[float, float, float, float]
    dt: float = 0.4
    # Largest |action| per step the simulator accepts; beyond it actions are clamped.
    max_translation: float = 0.03  # metres per step, per axis
    max_rotation: float = 0.25  # radians per step
    gripper_closed: bool = False  # gripper held closed for the whole episode
    description: str = ""
    extra: dict = field(default_factory=dict, compare=False, hash=False)
    # Where the imitation loop departs from its defaults for this task (the push tasks' values:
    # services.controller.imitation.ImitationSettings; veg imitate --help prints both).
    imitation: dict = field(default_factory=dict, compare=False, hash=False)

    @property
    def action_dim(self) -> int:
        return 4

    def exploration_var(self) -> tuple[float, float, float, float]:
        """The initial policy variance: ``controller_gains`` capped at (limit / 2)² per dimension
        (translation: ``max_translation``; rotation or tilt: ``max_rotation``; the stack gripper,
        a command in [0, 1]: 0.25²)."""
        fourth = 0.5 if self.action_space is ActionSpace.STACK else self.max_rotation
        limits = (self.max_translation,) * 3 + (fourth,)
        return tuple(min(float(g), (lim / 2.0) ** 2) for g, lim in zip(self.controller_gains, limits))  # type: ignore[return-value]


_PUSH_GAINS = (0.001, 0.001, 0.001, 0.02)
_STACK_GAINS = (0.001, 0.001, 0.001, 0.0)
_POUR_GAINS = (0.00125, 0.00125, 0.00125, 0.02)
# Tasks the loop's defaults were not tuned on: exploration at the task's own variance, and the
# policy kept by its mean execution's cost (the final arrangement of objects says less there).
_UNTUNED = {"init_var_scale": 1.0, "select": "cost"}

TASKS: dict[str, TaskSettings] = {
    t.name: t
    for t in [
        TaskSettings(
            "push-straight",
            ActionSpace.PUSH,
            30,
            8,
            EdgeWeights(hand=1.0, object=1.0, point=0.0),
            _PUSH_GAINS,
            description="push the yellow octagon along a straight line towards the purple ring",
        ),
        TaskSettings(
            "push-straight-grasped",
            ActionSpace.PUSH,
            30,
            8,
            EdgeWeights(hand=1.0, object=1.0, point=0.0),
            _PUSH_GAINS,
            gripper_closed=True,
            description="push along a straight line with the gripper kept closed",
        ),
        TaskSettings(
            "push-direction-change",
            ActionSpace.PUSH,
            30,
            8,
            EdgeWeights(hand=50.0, object=1.0, point=0.0),
            _PUSH_GAINS,
            description="push along a path with a 90 degree turn (needs a new contact point)",
        ),
        TaskSettings(
            "stack",
            ActionSpace.STACK,
            30,
            8,
            EdgeWeights(hand=1.0, object=1.0, point=0.0),
            _STACK_GAINS,
            description="grasp the yellow octagon and place it on the purple ring",
            # started along the hand's path with each gripper change once the gripper is there (common.gripper.wait_for_arrival),
            # seed 301's start itself stacks; PILQR's updates then lowered the cost while dropping the block, so the policy
            # kept is the one ending nearest the demonstration's arrangement (docs/measurements/imitation.md)
            imitation={"init_var_scale": 1.0, "select": "objects", "path": "hand"},
        ),
        TaskSettings(
            "stack-simple",
            ActionSpace.STACK,
            30,
            8,
            EdgeWeights(hand=1.0, object=1.0, point=0.0),
            _STACK_GAINS,
            description="place the already grasped yellow octagon on the purple ring",
            # started along the hand's path, seed 101 placed it from iteration 2 on (kept policy and 10/10 noisy rollouts);
            # held still at the start, 1 of 10 iterations succeeded and the kept one did not (docs/measurements/imitation.md)
            imitation={**_UNTUNED, "path": "hand"},
        ),
        TaskSettings(
            "pour",
            ActionSpace.POUR,
            20,
            10,
            EdgeWeights(hand=1.0, object=1.0, point=1.0),
            _POUR_GAINS,
            description="pour the spheres from the can into the mug",
            imitation=_UNTUNED,
        ),
    ]
}


def get_task(name: str) -> TaskSettings:
    """The settings of task ``name``; a ValueError lists the known tasks otherwise."""
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(TASKS)}") from None
