"""The visual entity graph at one step, node correspondence, the state layout and Eq. 1.

Nodes (paper section 3): object nodes (a name, a 3D centroid in the table frame, a detector
score, a ``stale`` flag for a last-known location kept through a miss, optionally the mask and
box), hand nodes (demonstrator: thumb tip, index tip, wrist) or gripper nodes (robot: left and
right fingertip, gripper centre), and point nodes (matched 3D points on an object).

Correspondence between the demonstration graph D and the robot graph I:

* objects by identity (their name); a robot-side object the demonstration never names
  (clutter) has no counterpart and takes no part;
* thumb tip and index tip <-> the two fingertips (which way round: ``GraphConfig.tip_pairing``),
  wrist <-> gripper centre (``GraphConfig.wrist_edge``);
* point nodes row by row (``points.match_points`` pairs them).

A node missing on either side drops out of that step's cost; a step left with no usable edge
is invalid (:class:`StepCost` ``valid`` False, ``value`` NaN), never a silent zero.

Edges (attention, ``attention.py``): anchor <-> every other corresponding object, anchor <->
each hand/gripper node, anchor <-> its point nodes. Every edge is an anchor-relative offset
``x_j - x_anchor``; :class:`GraphLayout` fixes the order of those offsets in the state vector
for all anchors the demonstration ever has (the paper's sum over anchors of
``(N_total - 1) * 3 + dim(phi)``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from common.tasks import EdgeWeights
from common.graph.config import GraphConfig

DEMO_HAND = ("thumb_tip", "index_tip", "wrist")
ROBOT_HAND = ("left_tip", "right_tip", "centre")
KINDS = ("object", "hand", "point")
PINCH = "pinch"  # demonstration: the midpoint of thumb and index tips (GraphConfig.centre_match)


def _point(v, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what}: expected 3 finite coordinates, got {np.asarray(v).tolist()}")
    return a


@dataclass(frozen=True)
class ObjectNode:
    """One detected object at one step (table frame, metres)."""

    name: str
    centroid: np.ndarray
    score: float = 1.0
    stale: bool = False  # last known location, kept through a detector miss
    mask: np.ndarray | None = None  # (H, W) bool, in the source camera's image
    box: np.ndarray | None = None  # (4,) x0, y0, x1, y1 pixels

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("object node without a name")
        object.__setattr__(self, "centroid", _point(self.centroid, f"object {self.name!r} centroid"))
        if self.mask is not None and np.asarray(self.mask).ndim != 2:
            raise ValueError(f"object {self.name!r}: mask must be (H, W), got shape {np.shape(self.mask)}")
        if self.box is not None and np.shape(self.box) != (4,):
            raise ValueError(f"object {self.name!r}: box must be 4 numbers, got shape {np.shape(self.box)}")


def object_nodes(msg, masks: bool = False) -> dict[str, ObjectNode]:
    """``{name: ObjectNode}`` of an objects service's message (``common.messages.ObjectDetections``), stale
    ones included and flagged; with ``masks``, each node keeps its mask and box (for point nodes)."""
    return {o.name: ObjectNode(o.name, o.centroid, float(o.score), bool(o.stale),
                               o.mask.astype(bool) if masks and o.mask is not None else None, o.box if masks else None)
            for o in msg.objects}


@dataclass(frozen=True)
class GraphFrame:
    """The graph of one side at one step. Missing nodes are simply absent.

    ``hand`` holds :data:`DEMO_HAND` names for ``side="demo"`` and :data:`ROBOT_HAND` names for
    ``side="robot"``; ``points`` maps an object name to its (n, 3) point nodes, row i of the
    demonstration's matched to row i of the robot's.
    """

    side: str
    objects: Mapping[str, ObjectNode] = field(default_factory=dict)
    hand: Mapping[str, np.ndarray] = field(default_factory=dict)
    points: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.side not in ("demo", "robot"):
            raise ValueError(f"graph side {self.side!r}: expected 'demo' or 'robot'")
        names = DEMO_HAND if self.side == "demo" else ROBOT_HAND
        for k in self.hand:
            if k not in names:
                raise ValueError(f"{self.side} hand node {k!r}: expected one of {', '.join(names)}")
        object.__setattr__(self, "hand", {k: _point(v, f"{self.side} hand node {k!r}") for k, v in self.hand.items()})
        for name, o in self.objects.items():
            if o.name != name:
                raise ValueError(f"object node {o.name!r} filed under {name!r}")
        pts = {}
        for name, v in self.points.items():
            a = np.asarray(v, np.float64)
            if a.ndim != 2 or a.shape[1] != 3:
                raise ValueError(f"{self.side} point nodes of {name!r}: expected (n, 3), got shape {a.shape}")
            pts[name] = a
        object.__setattr__(self, "points", pts)

    def position(self, node: str) -> np.ndarray | None:
        """Centroid of object ``node`` or position of hand node ``node``; None when missing. On the
        demonstration side ``"pinch"`` is the midpoint of the thumb and index tips."""
        if node in self.objects:
            return self.objects[node].centroid
        if node == PINCH and self.side == "demo" and node not in self.hand:
            t, i = self.hand.get("thumb_tip"), self.hand.get("index_tip")
            return None if t is None or i is None else 0.5 * (t + i)
        return self.hand.get(node)


def hand_pairs(pairing: str, wrist_edge: bool = True, centre: str = "wrist") -> list[tuple[str, str]]:
    """(demo node, robot node) pairs of the hand for a fixed ``pairing`` ('thumb-left'/'thumb-right');
    the gripper centre's counterpart is ``centre`` ('wrist' or 'pinch', ``GraphConfig.centre_match``)."""
    tips = {"thumb-left": [("thumb_tip", "left_tip"), ("index_tip", "right_tip")],
            "thumb-right": [("thumb_tip", "right_tip"), ("index_tip", "left_tip")]}
    if pairing not in tips:
        raise ValueError(f"fixed tip pairing {pairing!r}: expected 'thumb-left' or 'thumb-right'")
    return tips[pairing] + ([(centre, "centre")] if wrist_edge else [])


@dataclass(frozen=True)
class Block:
    """One anchor-relative entry of the graph state: ``node - anchor`` (3) or the point feature (1)."""

    kind: str  # "object", "hand" or "point"
    anchor: str
    node: str  # object name, robot hand node name, or "points"

    @property
    def size(self) -> int:
        return 1 if self.kind == "point" else 3


@dataclass(frozen=True)
class GraphLayout:
    """The graph part of the state: for every demonstration anchor (in order of first appearance)
    the offsets of every other demonstration object, of each gripper node, and the point feature.

    ``start`` is where the graph part begins in the full state (after the robot's own features).
    """

    objects: tuple[str, ...]
    anchors: tuple[str, ...]
    wrist_edge: bool = True
    start: int = 0
    blocks: tuple[Block, ...] = field(init=False)
    slices: Mapping[Block, slice] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if len(set(self.objects)) != len(self.objects):
            raise ValueError(f"graph layout: duplicate object names in {self.objects}")
        missing = [a for a in self.anchors if a not in self.objects]
        if missing:
            raise ValueError(f"graph layout: anchors {missing} are not demonstration objects {self.objects}")
        if not self.anchors:
            raise ValueError("graph layout needs at least one anchor (a demonstration object that moves)")
        hand = ROBOT_HAND if self.wrist_edge else ROBOT_HAND[:2]
        blocks: list[Block] = []
        for a in self.anchors:
            blocks += [Block("object", a, o) for o in self.objects if o != a]
            blocks += [Block("hand", a, h) for h in hand]
            blocks.append(Block("point", a, "points"))
        slices, i = {}, self.start
        for b in blocks:
            slices[b] = slice(i, i + b.size)
            i += b.size
        object.__setattr__(self, "blocks", tuple(blocks))
        object.__setattr__(self, "slices", slices)

    @property
    def dim(self) -> int:
        """Length of the graph part of the state."""
        return sum(b.size for b in self.blocks)

    def vector_blocks(self) -> list[Block]:
        return [b for b in self.blocks if b.kind != "point"]

    def point_blocks(self) -> list[Block]:
        return [b for b in self.blocks if b.kind == "point"]

    def describe(self) -> list[str]:
        """One line per block: state indices and meaning (for the README and logs)."""
        out = []
        for b in self.blocks:
            s = self.slices[b]
            what = "point feature phi" if b.kind == "point" else f"{b.node} - {b.anchor} (xyz)"
            out.append(f"[{s.start}:{s.stop}] {b.kind}: {what}")
        return out


def offsets(frame: GraphFrame, layout: GraphLayout, pairs: Sequence[tuple[str, str]] | None = None) -> np.ndarray:
    """(n_vector_blocks, 3) anchor-relative offsets of ``frame`` in layout order; NaN where a node
    or its anchor is missing. For the demonstration side, ``pairs`` (demo, robot) says which demo
    hand node stands in each robot hand block."""
    to_demo = dict((r, d) for d, r in pairs) if pairs is not None else {}
    rows = []
    for b in layout.vector_blocks():
        node = b.node
        if b.kind == "hand" and frame.side == "demo":
            node = to_demo.get(node, {"left_tip": "thumb_tip", "right_tip": "index_tip", "centre": "wrist"}[node])
        a, x = frame.position(b.anchor), frame.position(node)
        rows.append(np.full(3, np.nan) if a is None or x is None else x - a)
    return np.array(rows).reshape(-1, 3)


def edge_weights(layout: GraphLayout, weights: EdgeWeights) -> np.ndarray:
    """Tied weight per block of the layout, by edge type."""
    return np.array([{"object": weights.object, "hand": weights.hand, "point": weights.point}[b.kind]
                     for b in layout.blocks])


@dataclass(frozen=True)
class StepCost:
    """Eq. 1 at one step: ``value`` (NaN when invalid), per-block terms (NaN: not counted)."""

    value: float
    valid: bool
    terms: np.ndarray  # (n_blocks,) weighted norm per block of the layout; NaN where not counted
    reason: str = ""


def norm(d: np.ndarray, alpha: float = 0.0) -> np.ndarray:
    """``sqrt(alpha + |d|^2)`` along the last axis: the exact norm for alpha 0, the smoothed one else."""
    return np.sqrt(alpha + np.sum(d * d, axis=-1))


def step_cost(demo: GraphFrame, robot: GraphFrame, layout: GraphLayout, active: np.ndarray,
              weights: EdgeWeights, config: GraphConfig = GraphConfig(), alpha: float = 0.0,
              phi: Mapping[str, float] | None = None) -> StepCost:
    """Eq. 1 between two graphs: sum over attended blocks (``active``, (n_blocks,) bool, from
    ``attention.active_blocks``) with both sides present of ``w_type * |d_D - d_I|``.

    A block whose type weighs 0 is no edge (NaN term). ``phi`` maps an anchor to its point feature (``points.point_feature``); without it the point
    blocks drop out. ``alpha`` > 0 gives the smoothed norm the controller optimises.
    """
    active = np.asarray(active, bool)
    if active.shape != (len(layout.blocks),):
        raise ValueError(f"active mask shape {active.shape} != ({len(layout.blocks)},) blocks")
    w = edge_weights(layout, weights)
    xi = offsets(robot, layout)
    vec = [i for i, b in enumerate(layout.blocks) if b.kind != "point"]
    cm = config.centre_match
    pairings = ([hand_pairs(config.tip_pairing, layout.wrist_edge, cm)] if config.tip_pairing != "nearest"
                else [hand_pairs("thumb-left", layout.wrist_edge, cm), hand_pairs("thumb-right", layout.wrist_edge, cm)])
    best = None
    for pairs in pairings:
        terms = np.full(len(layout.blocks), np.nan)
        xd = offsets(demo, layout, pairs)
        t = w[vec] * norm(xd - xi, alpha)
        terms[vec] = np.where(active[vec] & (w[vec] > 0), t, np.nan)
        for i, b in enumerate(layout.blocks):
            if b.kind == "point" and active[i] and w[i] > 0 and phi is not None and b.anchor in phi and np.isfinite(phi[b.anchor]):
                terms[i] = w[i] * float(np.sqrt(alpha + phi[b.anchor] ** 2))
        if best is None or np.nansum(terms) < np.nansum(best):
            best = terms
    if not np.any(np.isfinite(best)):
        why = "no attended edge" if not active.any() else "every attended edge has a node missing on one side"
        return StepCost(float("nan"), False, best, why)
    return StepCost(float(np.nansum(best)), True, best)
