from dataclasses import replace

import numpy as np
import pytest

from common.tasks import EdgeWeights, get_task
from tests.helpers.graph_scenes import NAMES, demo_frame, layout, push_plan, robot_like
from services.controller.cost import Cost, evaluate_samples
from common.graph.attention import active_blocks
from common.graph.config import GraphConfig
from common.graph.cost import GraphCost
from common.graph.nodes import GraphFrame, ObjectNode, step_cost
from common.graph.state import graph_state

pytestmark = pytest.mark.unit

W = get_task("push-straight").edge_weights


def _costs(p, lay, robot_frames, **kw):
    return [step_cost(demo_frame(p, t), robot_frames[t], lay, active_blocks(lay, p.anchors[t]), W, **kw)
            for t in range(len(robot_frames))]


def test_identical_graphs_cost_zero():
    p, lay = push_plan(), layout()
    for c in _costs(p, lay, [robot_like(p, t) for t in range(30)]):
        assert c.valid and c.value == pytest.approx(0.0, abs=1e-12)


def test_translating_every_node_together_costs_zero():
    p, lay = push_plan(), layout()
    for c in _costs(p, lay, [robot_like(p, t, shift=(0.3, -0.2, 0.05)) for t in range(30)]):
        assert c.valid and c.value == pytest.approx(0.0, abs=1e-12)


def test_a_wrong_arrangement_costs_its_distance():
    p, lay = push_plan(), layout()
    r = robot_like(p, 20)
    moved = GraphFrame("robot", {**r.objects, "ring": ObjectNode("ring", r.objects["ring"].centroid + [0.05, 0, 0])},
                       r.hand)
    c = step_cost(demo_frame(p, 20), moved, lay, active_blocks(lay, p.anchors[20]), W)
    assert c.value == pytest.approx(W.object * 0.05)


def test_a_clutter_object_absent_from_the_demonstration_changes_nothing():
    p, lay = push_plan(), layout()
    base = [robot_like(p, t, shift=(0.01, 0.0, 0.0)) for t in range(30)]
    for r in base:  # make the robot's arrangement imperfect so the cost is not trivially 0
        r.hand["centre"] = r.hand["centre"] + [0.0, 0.02, 0.0]
    clutter = [GraphFrame("robot", {**r.objects, "mug": ObjectNode("mug", [0.0, 0.2, 0.03])}, r.hand) for r in base]
    a, b = _costs(p, lay, base), _costs(p, lay, clutter)
    assert all(x.value > 0 for x in a)
    assert [x.value for x in a] == [x.value for x in b]


def test_a_missing_node_drops_out_rather_than_zeroing_the_cost():
    p, lay = push_plan(), layout()
    r = robot_like(p, 20)
    off = {**r.hand, "left_tip": r.hand["left_tip"] + [0.03, 0, 0], "centre": r.hand["centre"] + [0, 0, 0.04]}
    full = step_cost(demo_frame(p, 20), GraphFrame("robot", r.objects, off), lay, active_blocks(lay, p.anchors[20]), W)
    no_tip = {k: v for k, v in off.items() if k != "left_tip"}
    c = step_cost(demo_frame(p, 20), GraphFrame("robot", r.objects, no_tip), lay, active_blocks(lay, p.anchors[20]),
                  W, GraphConfig(tip_pairing="thumb-left"))
    assert c.valid
    assert c.value == pytest.approx(W.hand * 0.04)  # the centre edge still counts
    assert full.value > c.value > 0
    left = [i for i, b in enumerate(lay.blocks) if b.node == "left_tip"][0]
    assert np.isnan(c.terms[left])
    # the same on the demonstration side
    d = demo_frame(p, 20)
    d_no = GraphFrame("demo", d.objects, {k: v for k, v in d.hand.items() if k != "thumb_tip"})
    c2 = step_cost(d_no, GraphFrame("robot", r.objects, off), lay, active_blocks(lay, p.anchors[20]), W,
                   GraphConfig(tip_pairing="thumb-left"))
    assert c2.valid and c2.value == pytest.approx(W.hand * 0.04)


def test_a_step_with_no_usable_graph_is_invalid():
    p, lay = push_plan(), layout()
    r = robot_like(p, 20)
    no_anchor = GraphFrame("robot", {"ring": r.objects["ring"]}, r.hand)
    c = step_cost(demo_frame(p, 20), no_anchor, lay, active_blocks(lay, p.anchors[20]), W)
    assert not c.valid and np.isnan(c.value) and "missing" in c.reason
    c = step_cost(demo_frame(p, 20), r, lay, np.zeros(len(lay.blocks), bool), W)
    assert not c.valid and np.isnan(c.value)


def _rollout_state(p, lay, shift=(0.0, 0.0, 0.0), noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    X = np.stack([np.concatenate([rng.standard_normal(lay.start), graph_state(robot_like(p, t, shift), lay, {"block": 0.0})])
                  for t in range(30)])
    X[:, lay.start:] += noise * rng.standard_normal((30, lay.dim))
    return X


def test_state_cost_equals_the_graph_cost_and_plugs_into_the_optimiser():
    p = push_plan()
    lay = layout(start=13)
    cost = GraphCost(lay, p, W, GraphConfig(alpha=1e-12), action_weight=0.0)
    assert isinstance(cost, Cost)
    X = _rollout_state(p, lay, shift=(0.2, 0.1, 0.0), noise=0.02, seed=3)
    U = np.zeros((30, 4))
    c = cost.eval(X, U)
    assert c.valid.all()
    # the graph-level Eq. 1 on the frames the state was built from
    for t in (0, 12, 25):
        off = X[t, 13:]
        objs = {"block": ObjectNode("block", [0.0, 0.0, 0.0]), "ring": ObjectNode("ring", off[0:3])}
        hand = {"left_tip": off[3:6], "right_tip": off[6:9], "centre": off[9:12]}
        ref = step_cost(demo_frame(p, t), GraphFrame("robot", objs, hand), lay, active_blocks(lay, p.anchors[t]), W,
                        alpha=1e-12, phi={"block": off[12]})
        assert c.l[t] == pytest.approx(ref.value, rel=1e-6)
    assert np.allclose(cost.eval(_rollout_state(p, lay, (0.5, 0, 0)), U).l, 0.0, atol=1e-5)
    cs, approx = evaluate_samples(cost, X[None], U[None])
    assert np.isfinite(cs).all() and approx.Cm.shape == (30, 13 + lay.dim + 4, 13 + lay.dim + 4)


@pytest.mark.parametrize("pairing,centre", [("thumb-left", "wrist"), ("nearest", "wrist"), ("nearest", "pinch")])
def test_gradient_and_hessian_agree_with_finite_differences(pairing, centre):
    p = push_plan()
    lay = layout(start=13)
    w = EdgeWeights(hand=2.0, object=1.0, point=0.5)
    cost = GraphCost(lay, p, w, GraphConfig(alpha=1e-3, tip_pairing=pairing, centre_match=centre),
                     action_weight=np.array([1e-2, 2e-2, 3e-2, 4e-2]))
    X = _rollout_state(p, lay, noise=0.03, seed=5)
    X[:, lay.start + 12] = np.abs(X[:, lay.start + 12]) + 0.01  # phi is a mean distance
    U = np.random.default_rng(6).standard_normal((30, 4))
    c = cost.eval(X, U)
    h = 1e-6
    for i in range(X.shape[1]):
        Xp, Xm = X.copy(), X.copy()
        Xp[:, i] += h
        Xm[:, i] -= h
        cp, cm = cost.eval(Xp, U), cost.eval(Xm, U)
        np.testing.assert_allclose(c.lx[:, i], (cp.l - cm.l) / (2 * h), rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(c.lxx[:, :, i], (cp.lx - cm.lx) / (2 * h), rtol=1e-4, atol=1e-5)
    for j in range(4):
        Up, Um = U.copy(), U.copy()
        Up[:, j] += h
        Um[:, j] -= h
        np.testing.assert_allclose(c.lu[:, j], (cost.eval(X, Up).l - cost.eval(X, Um).l) / (2 * h), rtol=1e-5, atol=1e-8)
    assert np.all(np.linalg.eigvalsh(c.lxx) > -1e-9)  # Gauss-Newton: positive semi-definite


def test_state_cost_missing_entries_drop_out_and_empty_steps_are_invalid():
    p = push_plan()
    lay = layout(start=13)
    cost = GraphCost(lay, p, W, GraphConfig(tip_pairing="thumb-left"))
    X = _rollout_state(p, lay, noise=0.02, seed=1)
    U = np.zeros((30, 4))
    base = cost.eval(X, U)
    Xm = X.copy()
    Xm[4, 13 + 3:13 + 6] = np.nan  # left fingertip missing at step 4
    Xm[7, 13:] = np.nan  # anchor missing at step 7: nothing left
    c = cost.eval(Xm, U)
    assert c.valid[4] and 0 < c.l[4] < base.l[4]
    assert not np.any(np.isnan(c.lx[4])) and np.all(c.lx[4, 16:19] == 0)
    assert not c.valid[7] and np.isnan(c.l[7]) and np.all(c.lx[7] == 0)
    keep = np.ones(30, bool)
    keep[[4, 7]] = False
    np.testing.assert_allclose(c.l[keep], base.l[keep])
    with pytest.raises(ValueError, match="non-finite"):
        evaluate_samples(cost, Xm[None], U[None])


def test_nearest_pairing_accepts_a_gripper_turned_half_way_round():
    p, lay = push_plan(), layout()
    flipped = [robot_like(p, t, pairing="thumb-right") for t in range(30)]
    assert all(c.value == pytest.approx(0, abs=1e-12) for c in _costs(p, lay, flipped))
    fixed = _costs(p, lay, flipped, config=GraphConfig(tip_pairing="thumb-left"))
    assert all(c.value > 0.03 for c in fixed)


def test_cost_refuses_a_plan_of_other_objects_or_length():
    p = push_plan()
    with pytest.raises(ValueError, match="layout objects"):
        GraphCost(layout().__class__(("ring", "block"), ("block",)), p, W)
    cost = GraphCost(layout(13), p, W)
    with pytest.raises(ValueError, match="steps"):
        cost.eval(np.zeros((29, 13 + cost.layout.dim)), np.zeros((29, 4)))
    assert NAMES == p.names


def test_a_zero_weight_edge_type_does_not_make_a_step_valid():
    p = push_plan()
    lay = layout(start=13)
    X = _rollout_state(p, lay, noise=0.02)
    X[3, 13:13 + 12] = np.nan  # only the point feature is left at step 3 ...
    U = np.zeros((30, 4))
    assert not GraphCost(lay, p, W).eval(X, U).valid[3]  # ... and push-straight does not weigh points
    assert GraphCost(lay, p, EdgeWeights(point=1.0)).eval(X, U).valid[3]


def _turned(frame: GraphFrame, R: np.ndarray, pivot: np.ndarray, shift=(0.0, 0.0, 0.0)) -> GraphFrame:
    def f(x):
        return (np.asarray(x) - pivot) @ R.T + pivot + np.asarray(shift)
    return GraphFrame("robot", {n: ObjectNode(n, f(o.centroid)) for n, o in frame.objects.items()},
                      {k: f(v) for k, v in frame.hand.items()})


@pytest.mark.parametrize("angle", [0.4, -1.2, 3.0])
def test_registered_cost_is_invariant_to_turning_the_robot_scene(angle):
    """Rotation awareness: a robot scene turned (and moved) as a whole about the vertical, with
    the demonstration registered to its start arrangement, costs what the unturned one does -
    zero when it reproduces the demonstration, the same when it does not."""
    from common.graph.attention import register_plan, rotation_z

    p, lay = push_plan(), layout()
    R, pivot = rotation_z(angle), p.objects[0, 0]
    frames = [robot_like(p, t, shift=(0.0, 0.0, 0.0)) for t in range(30)]
    bad = [GraphFrame("robot", {**r.objects, "ring": ObjectNode("ring", r.objects["ring"].centroid + [0.0, 0.03 * (t >= 20), 0.0])},
                      {**r.hand, "centre": r.hand["centre"] + [0.02, 0.0, 0.0]}) for t, r in enumerate(frames)]
    cost_plain = GraphCost(lay, p, W)
    for rob in (frames, bad):
        turned = [_turned(r, R, pivot, (0.1, -0.05, 0.0)) for r in rob]
        q, ang = register_plan(p, {n: o.centroid for n, o in turned[0].objects.items()})
        assert ang == pytest.approx((angle + np.pi) % (2 * np.pi) - np.pi)
        X0 = np.array([graph_state(r, lay) for r in rob])
        X1 = np.array([graph_state(r, lay) for r in turned])
        U = np.zeros((30, 4))
        c0, c1 = cost_plain.eval(X0, U).l, GraphCost(lay, q, W).eval(X1, U).l
        np.testing.assert_allclose(c1, c0, atol=1e-12)
        # unregistered, the turned scene costs more than the unturned one (table-frame offsets)
        assert cost_plain.eval(X1, U).l.sum() > c0.sum() + 0.1
    np.testing.assert_allclose(cost_plain.eval(np.array([graph_state(r, lay) for r in frames]), U).l,
                               np.sqrt(GraphConfig().alpha) * 4, atol=1e-9)  # identical: 4 edges at the smoothing floor


def test_register_plan_ignores_clutter_and_keeps_lengths_and_anchors():
    from common.graph.attention import layout_rotation, register_plan

    p = push_plan()
    start = {"block": p.objects[0, 0] + [0.02, 0.0, 0.0], "ring": p.objects[0, 1] + [0.0, 0.05, 0.0]}
    q, ang = register_plan(p, start)
    q2, ang2 = register_plan(p, {**start, "mug": np.array([0.3, 0.3, 0.0])})
    assert ang2 == ang and np.array_equal(q2.objects, q.objects)  # an object the demo never names: no part
    d = np.linalg.norm(q.hand - q.objects[:, :1], axis=2)
    np.testing.assert_allclose(d, np.linalg.norm(p.hand - p.objects[:, :1], axis=2), atol=1e-12)
    np.testing.assert_array_equal(q.anchors, p.anchors)
    u = (q.objects[0, 1] - q.objects[0, 0])[:2]
    v = (start["ring"] - start["block"])[:2]
    assert u[0] * v[1] - u[1] * v[0] == pytest.approx(0.0, abs=1e-12) and u @ v > 0  # same direction
    assert layout_rotation({"block": np.zeros(3)}, {"block": np.ones(3)}, "block") == 0.0  # nothing to turn by
    with pytest.raises(ValueError, match="pivot"):
        layout_rotation({"ring": np.zeros(3)}, {"ring": np.zeros(3)}, "block")


def test_centre_to_pinch_pins_a_closed_gripper_across_the_pinch():
    """A closed gripper's tips coincide: against the thumb and index tips alone its place along the
    thumb-index segment is free (a flat sum of distances); matching its centre to the pinch (the
    thumb-index midpoint) makes the midpoint the unique minimum. Graph level and state level agree."""
    p, lay = push_plan(), layout()
    t = 20
    thumb, index, _ = p.hand[t]
    mid = 0.5 * (thumb + index)
    across = (index - thumb) / np.linalg.norm(index - thumb)
    objs = robot_like(p, t).objects

    def closed(c):
        return GraphFrame("robot", objs, {"left_tip": c, "right_tip": c, "centre": c})

    act = active_blocks(lay, p.anchors[t])
    tips_only = GraphConfig(centre_match="wrist")
    for cfg, flat in ((tips_only, True), (GraphConfig(centre_match="pinch"), False)):
        a = step_cost(demo_frame(p, t), closed(mid), lay, act, W, cfg)
        b = step_cost(demo_frame(p, t), closed(mid + 0.008 * across), lay, act, W, cfg)
        tip_terms = [i for i, blk in enumerate(lay.blocks) if blk.kind == "hand" and blk.node != "centre"]
        if flat:  # the tip edges alone cannot tell
            assert np.nansum(a.terms[tip_terms]) == pytest.approx(np.nansum(b.terms[tip_terms]), abs=1e-12)
        else:
            assert b.value == pytest.approx(a.value + W.hand * 0.008, abs=1e-9)
            X = np.array([graph_state(closed(mid), lay), graph_state(closed(mid + 0.008 * across), lay)])
            pl = replace(p, objects=p.objects[[t, t]], hand=p.hand[[t, t]], anchors=p.anchors[[t, t]])
            state = GraphCost(lay, pl, W, GraphConfig(centre_match="pinch", alpha=1e-12), action_weight=0.0)
            l = state.eval(X, np.zeros((2, 4))).l
            assert l[1] - l[0] == pytest.approx(W.hand * 0.008, abs=1e-6)
    with pytest.raises(ValueError, match="centre_match"):
        GraphConfig(centre_match="elbow")
