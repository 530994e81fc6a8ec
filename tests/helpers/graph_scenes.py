"""Synthetic demonstrations and robot graphs for the graph tests (no simulator)."""

from __future__ import annotations

import numpy as np

from common.graph.attention import plan
from common.graph.nodes import GraphFrame, GraphLayout, ObjectNode

NAMES = ("block", "ring")
STAMPS = np.arange(40) * 0.1  # 10 Hz demonstration, 4 s


def push_demo(jitter: float = 0.0, seed: int = 0):
    """Hand reaches the block (frames 0-14), pushes it 12 cm along +x (15-29), holds still (30-39)."""
    rng = np.random.default_rng(seed)
    T = len(STAMPS)
    block = np.tile([-0.10, 0.0, 0.02], (T, 1))
    ring = np.tile([0.15, 0.0, 0.01], (T, 1))
    push = np.clip((np.arange(T) - 15) / 14, 0, 1)
    block[:, 0] += 0.12 * push
    grip = block + np.array([-0.04, 0.0, 0.0])
    reach = np.clip(np.arange(T) / 14, 0, 1)[:, None]
    start = np.array([-0.30, 0.10, 0.15])
    grip = np.where(np.arange(T)[:, None] < 15, start + reach * (grip - start), grip)
    hand = np.stack([grip + [0, -0.02, 0], grip + [0, 0.02, 0], grip + [0, 0, 0.09]], axis=1)
    tracks = np.stack([block, ring], axis=1) + jitter * rng.standard_normal((T, 2, 3))
    return tracks, hand


def push_plan(T: int = 30, **kw):
    tracks, hand = push_demo(**kw)
    return plan(NAMES, tracks, hand, STAMPS, T)


def layout(start: int = 0, wrist_edge: bool = True) -> GraphLayout:
    return GraphLayout(NAMES, ("block",), wrist_edge, start)


def demo_frame(p, t: int) -> GraphFrame:
    objs = {n: ObjectNode(n, p.objects[t, j]) for j, n in enumerate(p.names) if np.all(np.isfinite(p.objects[t, j]))}
    hand = {n: p.hand[t, k] for k, n in enumerate(("thumb_tip", "index_tip", "wrist")) if np.all(np.isfinite(p.hand[t, k]))}
    return GraphFrame("demo", objs, hand)


def robot_like(p, t: int, shift=(0.0, 0.0, 0.0), pairing: str = "thumb-left") -> GraphFrame:
    """The robot graph that reproduces the demonstration at step t, translated by ``shift``."""
    s = np.asarray(shift, float)
    objs = {n: ObjectNode(n, p.objects[t, j] + s) for j, n in enumerate(p.names)}
    thumb, index, wrist = p.hand[t]
    left, right = (thumb, index) if pairing == "thumb-left" else (index, thumb)
    return GraphFrame("robot", objs, {"left_tip": left + s, "right_tip": right + s, "centre": wrist + s})


def demo_graph():
    """A push-straight demonstration file's content (plan only): the graph service's and registration's tests."""
    from common.graph.config import GraphConfig
    from common.graph.demo import ImitationDemo
    from common.robot_features import ROBOT_DIM
    from common.tasks import get_task

    p = push_plan(T=30)
    return ImitationDemo("push-straight", "groundtruth", 7, p, GraphLayout(NAMES, p.anchor_order(), True, ROBOT_DIM),
                         get_task("push-straight").edge_weights, GraphConfig(), "closed", 0.1, np.full(30, 0.02))


def pinched_push_frames():
    """``push_demo`` as ``veg demo parse`` gives it (a DemoGraph of push-straight), the demonstrator pinching (2 cm)."""
    from common.graph import demo_graph
    from common.graph.config import GraphConfig

    tracks, hand = push_demo()
    n = len(STAMPS)
    return demo_graph.build(NAMES, STAMPS, tracks, np.zeros((n, 2), bool), hand, np.full(n, 0.02), np.ones(n, bool), [],
                            {"perception": "learned", "task": "push-straight", "seed": 3}, GraphConfig())
