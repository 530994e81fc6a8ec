"""A held object moves with the gripper: the robot side's stale object nodes while the gripper carries them.

A detector that loses an object keeps its last known location (the paper's stale node). An object
the gripper holds is the one it loses most: the fingers and the hand hide it from the camera for the
whole carry (stack, seed 301: the octagon stale from the lift to the release, 12 of 30 steps). Its
last location is then where it was picked up, and the graph cost counts the carry as the gripper
leaving the block behind; the stacking runs' cheapest executions were those that dropped the block.

:class:`HeldObjects` uses the robot's own state, never the simulator's: an object seen fresh within
``near`` of the grip point keeps its offset to it; while the gripper is closed on something (its
opening between ``closed_below`` and ``open_above``: it stopped short of closing, as on an object)
a stale node with such an offset is placed at the grip point plus that offset; after the release it
stays where it was carried to until the detector sees it again.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from common.graph.nodes import ObjectNode
from common.graph.timing import NEAR_M  # an object's centre this close to the grip point: at it, can be in the gripper
CLOSED_BELOW_M = 0.01  # a finger opening below this: closed on nothing
OPEN_ABOVE_M = 0.075  # ... above it: open (the Panda's 8 cm less a margin)


class HeldObjects:
    """Per episode: the offsets of objects at the grip point, and where carried objects were left."""

    def __init__(self, near: float = NEAR_M, closed_below: float = CLOSED_BELOW_M, open_above: float = OPEN_ABOVE_M) -> None:
        self.near, self.closed_below, self.open_above = near, closed_below, open_above
        self._episode: object = None
        self._offset: dict[str, np.ndarray] = {}
        self._left: dict[str, np.ndarray] = {}
        self.carried = 0  # stale nodes placed with the gripper (counted for the service's stats)

    def holding(self, opening: float) -> bool:
        return self.closed_below < float(opening) < self.open_above

    def update(self, objs: dict[str, ObjectNode], grip: np.ndarray, opening: float, episode: object = None) -> dict[str, ObjectNode]:
        """``objs`` with each stale node the gripper holds (or has carried) where the gripper took it."""
        if episode != self._episode:
            self._episode, self._offset, self._left = episode, {}, {}
        grip = np.asarray(grip, float)
        if not np.all(np.isfinite(grip)):
            return objs
        held = self.holding(opening)
        out = dict(objs)
        for name, node in objs.items():
            if not node.stale:
                self._left.pop(name, None)
                off = node.centroid - grip
                if np.linalg.norm(off) <= self.near:
                    self._offset[name] = off
                else:
                    self._offset.pop(name, None)
                continue
            if held and name in self._offset:
                self._left[name] = grip + self._offset[name]
                self.carried += 1
            elif not held:
                self._offset.pop(name, None)
            if name in self._left:
                out[name] = replace(node, centroid=self._left[name])
        return out
