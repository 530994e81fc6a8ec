"""A stale object node in the closed gripper moves with it, from the robot's own state (common/graph/carry.py)."""

import numpy as np
import pytest

from common.graph.carry import HeldObjects
from common.graph.nodes import ObjectNode

pytestmark = pytest.mark.unit

OPEN, HOLDING, EMPTY = 0.08, 0.054, 0.0


def node(name, xyz, stale=False):
    return ObjectNode(name, np.asarray(xyz, float), stale=stale)


def test_a_block_hidden_in_the_closed_gripper_is_carried_and_left_where_it_was_let_go():
    h = HeldObjects()
    ring = node("ring", [0.1, -0.1, 0.008])
    # seen at the grip point while the gripper closes on it, 0.5 cm below the grasp target
    got = h.update({"block": node("block", [0.0, 0.0, 0.02]), "ring": ring}, np.array([0.0, 0.0, 0.025]), HOLDING, episode=1)
    assert np.allclose(got["block"].centroid, [0.0, 0.0, 0.02])
    # lifted and carried, hidden by the fingers: the detector's stale node stays behind, the carried one follows
    for grip in ([0.0, 0.0, 0.08], [0.05, -0.05, 0.08], [0.1, -0.1, 0.05]):
        got = h.update({"block": node("block", [0.0, 0.0, 0.02], stale=True), "ring": ring}, np.array(grip), HOLDING, episode=1)
        assert np.allclose(got["block"].centroid, np.array(grip) + [0.0, 0.0, -0.005]) and got["block"].stale
        assert got["ring"] is ring
    # let go and still hidden: where it was carried to, not where it was picked up
    got = h.update({"block": node("block", [0.0, 0.0, 0.02], stale=True)}, np.array([0.1, -0.1, 0.1]), OPEN, episode=1)
    assert np.allclose(got["block"].centroid, [0.1, -0.1, 0.045])
    # seen again: the detector's own
    got = h.update({"block": node("block", [0.1, -0.1, 0.04])}, np.array([0.1, -0.1, 0.12]), OPEN, episode=1)
    assert np.allclose(got["block"].centroid, [0.1, -0.1, 0.04]) and h.carried == 3


def test_nothing_is_carried_by_an_open_or_empty_gripper_from_afar_or_into_the_next_episode():
    for opening in (OPEN, EMPTY):  # open, or closed on nothing (a pinched push)
        h = HeldObjects()
        h.update({"block": node("block", [0.0, 0.0, 0.02])}, np.array([0.0, 0.0, 0.03]), opening, episode=1)
        got = h.update({"block": node("block", [0.0, 0.0, 0.02], stale=True)}, np.array([0.1, 0.0, 0.1]), opening, episode=1)
        assert np.allclose(got["block"].centroid, [0.0, 0.0, 0.02])
    h = HeldObjects()
    h.update({"block": node("block", [0.0, 0.0, 0.02])}, np.array([0.0, 0.12, 0.03]), HOLDING, episode=1)  # 12 cm away: not held
    got = h.update({"block": node("block", [0.0, 0.0, 0.02], stale=True)}, np.array([0.1, 0.1, 0.1]), HOLDING, episode=1)
    assert np.allclose(got["block"].centroid, [0.0, 0.0, 0.02])
    h = HeldObjects()
    h.update({"block": node("block", [0.0, 0.0, 0.02])}, np.array([0.0, 0.0, 0.02]), HOLDING, episode=1)
    got = h.update({"block": node("block", [0.0, 0.0, 0.02], stale=True)}, np.array([0.1, 0.0, 0.1]), HOLDING, episode=2)
    assert np.allclose(got["block"].centroid, [0.0, 0.0, 0.02]) and h.carried == 0  # a reset forgets what was held
    assert h.update({"block": node("block", [0.0, 0.0, 0.02], stale=True)}, np.array([np.nan, 0, 0]), HOLDING, episode=2)["block"].centroid[0] == 0.0
