"""The graph drawn on a camera frame: nodes projected with the frame's calibration, attended edges
between them (``veg overlay``'s sheets and the learning run's ``final_rollout.png``).

Nodes: the anchor red, other objects green, the hand's or gripper's nodes blue; edges yellow; a
legend in the corner. OpenCV draws (imported when a picture is made).
"""

from __future__ import annotations

import numpy as np

from common.graph.attention import active_blocks
from common.graph.nodes import ROBOT_HAND, GraphLayout
from common.pinhole import project

COLOURS = {"anchor": (40, 40, 230), "object": (40, 180, 40), "hand": (230, 120, 30), "edge": (0, 220, 255)}  # BGR
LEGEND = (("anchor", "anchor"), ("object", "object"), ("hand", "hand / gripper"), ("edge", "attended edge"))


def draw_graph(rgb: np.ndarray, K: np.ndarray, pose: np.ndarray, nodes: dict[str, np.ndarray], kinds: dict[str, str],
               edges: list[tuple[str, str]], label: str, legend: bool = False) -> np.ndarray:
    """A BGR copy of ``rgb`` with ``edges`` (node name pairs) and ``nodes`` (name -> table-frame xyz)
    drawn, ``label`` on a dark band at the top; ``legend``: the colours' key in the bottom left."""
    import cv2  # here: importing OpenCV changes process state (see common.preview)

    img = np.ascontiguousarray(np.asarray(rgb, np.uint8)[..., ::-1])
    px = {n: project(np.asarray(x, float), K, pose) for n, x in nodes.items() if np.all(np.isfinite(x))}  # (u, v), depth
    px = {n: tuple(int(round(c)) for c in uv) for n, (uv, z) in px.items()
          if np.isfinite(z) and z > 1e-6 and np.all(np.abs(uv) < 1e5)}  # not behind the camera, not off to infinity
    for a, b in edges:
        if a in px and b in px:
            cv2.line(img, px[a], px[b], COLOURS["edge"], 1, cv2.LINE_AA)
    for n, p in px.items():
        cv2.circle(img, p, 5 if kinds.get(n) != "hand" else 3, COLOURS[kinds.get(n, "object")], -1, cv2.LINE_AA)
    cv2.rectangle(img, (0, 0), (img.shape[1] - 1, 20), (30, 30, 30), -1)  # a dark band: the label reads on any scene
    cv2.putText(img, label, (5, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    if legend:
        y0 = img.shape[0] - 14 * len(LEGEND) - 6
        cv2.rectangle(img, (0, y0 - 4), (118, img.shape[0] - 1), (30, 30, 30), -1)
        for i, (kind, text) in enumerate(LEGEND):
            y = y0 + 14 * i + 6
            if kind == "edge":
                cv2.line(img, (5, y), (15, y), COLOURS[kind], 2, cv2.LINE_AA)
            else:
                cv2.circle(img, (10, y), 4, COLOURS[kind], -1, cv2.LINE_AA)
            cv2.putText(img, text, (20, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def attended_edges(lay: GraphLayout, anchor_row: np.ndarray, hand: tuple[str, ...]) -> list[tuple[str, str]]:
    """(anchor, node) pairs of the attended vector blocks at one step; ``hand`` names the side's hand
    nodes in the order of ``ROBOT_HAND`` (left tip, right tip, centre)."""
    act = active_blocks(lay, anchor_row)
    out = []
    for on, b in zip(act, lay.blocks):
        if on and b.kind != "point":
            out.append((b.anchor, hand[ROBOT_HAND.index(b.node)] if b.kind == "hand" else b.node))
    return out


def drawn_graph(frame, names: tuple[str, ...] | list[str], anchor_row: np.ndarray | None, lay: GraphLayout | None,
                ) -> tuple[list[str], list[str], np.ndarray, np.ndarray]:
    """The robot side's graph at one step as ``GraphState`` carries it for views: node names, kinds
    ("anchor" / "object" / "hand"), table-frame positions (N, 3) (NaN missing) and the attended
    edges (E, 2) as node indices. ``names``: the demonstration's objects; ``anchor_row`` the step's
    anchors (None past the demonstration: no anchor, no edges)."""
    row = np.zeros(len(names), bool) if anchor_row is None else np.asarray(anchor_row, bool)
    node_names = list(names) + list(ROBOT_HAND)
    kinds = ["anchor" if a else "object" for a in row] + ["hand"] * len(ROBOT_HAND)
    pos = np.full((len(node_names), 3), np.nan)
    for i, n in enumerate(node_names):
        p = frame.position(n)
        if p is not None:
            pos[i] = p
    edges = attended_edges(lay, row, ROBOT_HAND) if anchor_row is not None and lay is not None else []
    at = {n: i for i, n in enumerate(node_names)}
    idx = np.array([(at[a], at[b]) for a, b in edges if a in at and b in at], np.int64).reshape(-1, 2)
    return node_names, kinds, pos, idx
