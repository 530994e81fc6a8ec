"""The graph cost on simulated executions with ground-truth perception (the named oracle)."""

import numpy as np
import pytest

from common.graph.attention import active_blocks, demo_frame, plan
from common.graph.config import GraphConfig
from common.graph.nodes import GraphFrame, GraphLayout, step_cost
from common.tasks import get_task
from services.controller.oracle import demo_tracks
from services.sim.api import SimNode, run_demonstration
from tools import scripted as gt

pytestmark = [pytest.mark.unit, pytest.mark.slow]


@pytest.fixture(scope="module")
def stacking():
    with SimNode() as node:
        frames = [node.ground_truth() for _ in run_demonstration(node, "stack", 0)]
        names, tracks, hand, stamps = demo_tracks(frames, ("block", "ring"), get_task("stack").dt)
        p = plan(names, tracks, hand, stamps, len(stamps))
        runs = {v: gt.scripted_stack(node, 1, v) for v in ("correct", "wrong", "halfway", "cluttered")}
    return p, runs


def _costs(p, frames):
    lay = GraphLayout(p.names, p.anchor_order())
    w = get_task("stack").edge_weights
    return np.array([step_cost(demo_frame(p, t), f, lay, active_blocks(lay, p.anchors[t]), w, GraphConfig()).value
                     for t, f in enumerate(frames)])


def test_the_block_is_the_anchor_of_the_stacking_demonstration(stacking):
    p, _ = stacking
    assert p.anchor_order() == ("yellow_octagon",) and p.anchors[:, 0].all()


def test_a_correct_stack_costs_less_than_a_wrong_or_unfinished_one(stacking):
    p, runs = stacking
    assert runs["correct"][1] and not runs["wrong"][1] and not runs["halfway"][1]
    c = {k: _costs(p, f) for k, (f, _) in runs.items()}
    assert c["correct"].mean() < c["halfway"].mean() < c["wrong"].mean()
    assert c["correct"][-1] < c["halfway"][-1] and c["correct"][-1] < c["wrong"][-1]
    np.testing.assert_allclose(c["halfway"][:15], c["correct"][:15], atol=0.01)  # same until it stops


def test_simulated_clutter_changes_nothing(stacking):
    p, runs = stacking
    frames, ok = runs["cluttered"]
    assert ok and any(n.startswith("distractor") for n in frames[0].objects)
    bare = [GraphFrame("robot", {n: o for n, o in f.objects.items() if n in p.names}, f.hand) for f in frames]
    np.testing.assert_array_equal(_costs(p, frames), _costs(p, bare))
