"""The controller's state (paper 3.3): robot features, then the graph's anchor-relative offsets
and point features in ``GraphLayout`` order. NaN marks a robot-side node that is missing
(``GraphCost`` drops those blocks; the rollout loop must impute or drop them before fitting
dynamics). Layout: services/graph/README.md.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from common.graph.kinematics import robot_nodes
from common.graph.nodes import GraphFrame, GraphLayout, ObjectNode, offsets
from common.graph.points import point_feature


def robot_frame(objects: Mapping[str, ObjectNode] | list[ObjectNode], state) -> GraphFrame:
    """The robot-side graph: detected objects plus gripper nodes by forward kinematics of ``state``."""
    objs = objects if isinstance(objects, Mapping) else {o.name: o for o in objects}
    return GraphFrame("robot", dict(objs), robot_nodes(state))


def point_features(demo: GraphFrame, robot: GraphFrame, layout: GraphLayout) -> dict[str, float]:
    """phi per layout anchor from the row-matched point nodes of both frames (NaN when missing)."""
    out = {}
    for a in layout.anchors:
        ad, ai = demo.position(a), robot.position(a)
        if ad is None or ai is None or a not in demo.points or a not in robot.points:
            out[a] = float("nan")
        else:
            out[a] = point_feature(demo.points[a], ad, robot.points[a], ai)
    return out


def graph_state(robot: GraphFrame, layout: GraphLayout, phi: Mapping[str, float] | None = None) -> np.ndarray:
    """(layout.dim,) graph part of the state; NaN where a node (or phi) is missing."""
    if robot.side != "robot":
        raise ValueError("graph_state takes the robot-side graph")
    x = np.full(layout.dim, np.nan)
    off = offsets(robot, layout)
    k = 0
    for b in layout.blocks:
        s = layout.slices[b]
        s = slice(s.start - layout.start, s.stop - layout.start)
        if b.kind == "point":
            x[s] = np.nan if phi is None else phi.get(b.anchor, np.nan)
        else:
            x[s] = off[k]
            k += 1
    return x


def full_state(robot_features: np.ndarray, robot: GraphFrame, layout: GraphLayout,
               phi: Mapping[str, float] | None = None) -> np.ndarray:
    """Robot features (joints, end effector, ...) followed by the graph part."""
    rf = np.asarray(robot_features, float).ravel()
    if rf.size != layout.start:
        raise ValueError(f"robot features have {rf.size} entries, the layout starts the graph at {layout.start}")
    return np.concatenate([rf, graph_state(robot, layout, phi)])
