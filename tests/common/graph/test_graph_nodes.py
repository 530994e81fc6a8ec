import numpy as np
import pytest

from common.messages import RobotState
from tests.helpers.graph_scenes import layout
from services.controller.rollout import ROBOT_DIM
from common.graph.nodes import GraphFrame, GraphLayout, ObjectNode
from common.graph.state import full_state, graph_state, point_features, robot_frame

pytestmark = pytest.mark.unit


def test_layout_of_push_straight_as_the_readme_says():
    lay = GraphLayout(("block", "ring"), ("block",), start=ROBOT_DIM)
    assert lay.dim == 13 and lay.start + lay.dim == 26
    lines = lay.describe()
    assert lines[0] == "[13:16] object: ring - block (xyz)" and lines[-1] == "[25:26] point: point feature phi"
    assert GraphLayout(("block", "ring"), ("block",), wrist_edge=False).dim == 10
    two = GraphLayout(("a", "b", "c"), ("a", "c"))
    assert two.dim == 2 * (3 * 2 + 9 + 1)  # per anchor: (N_total - 1) * 3 + dim(phi), hand = 3 nodes


def test_robot_state_to_the_controller_state():
    msg = RobotState(t=3, joint_positions=np.arange(7.0), ee_position=np.array([0.1, 0.0, 0.1]),
                     ee_quaternion=np.array([1.0, 0.0, 0.0, 0.0]), gripper=0.04)
    objs = [ObjectNode("block", [0.0, 0.0, 0.02]), ObjectNode("ring", [0.2, 0.0, 0.01]),
            ObjectNode("mug", [0.0, 0.3, 0.05])]  # clutter: no slot in the state
    frame = robot_frame(objs, msg)
    lay = layout(start=ROBOT_DIM)
    x = full_state(np.zeros(ROBOT_DIM), frame, lay, {"block": 0.01})
    assert x.shape == (26,)
    np.testing.assert_allclose(x[13:16], [0.2, 0.0, -0.01])
    # Rx(pi): the hand's y axis points along -y, so the left fingertip is at -y
    np.testing.assert_allclose(x[16:19], [0.1, -0.02, 0.08], atol=1e-12)
    np.testing.assert_allclose(x[19:22], [0.1, 0.02, 0.08], atol=1e-12)
    np.testing.assert_allclose(x[22:25], [0.1, 0.0, 0.08])
    assert x[25] == 0.01
    no_ring = GraphFrame("robot", {"block": frame.objects["block"]}, frame.hand)
    g = graph_state(no_ring, lay)
    assert np.isnan(g[0:3]).all() and np.isnan(g[12]) and np.isfinite(g[3:12]).all()
    with pytest.raises(ValueError, match="robot features"):
        full_state(np.zeros(5), frame, lay)


def test_point_features_from_matched_nodes():
    lay = layout()
    d = GraphFrame("demo", {"block": ObjectNode("block", [0, 0, 0])}, points={"block": np.eye(3)})
    r = GraphFrame("robot", {"block": ObjectNode("block", [1, 1, 1])}, points={"block": np.eye(3) + 1 + [0, 0, 0.02]})
    assert point_features(d, r, lay)["block"] == pytest.approx(0.02)
    assert np.isnan(point_features(d, GraphFrame("robot", r.objects), lay)["block"])


def test_bad_nodes_are_refused_with_their_name():
    with pytest.raises(ValueError, match="'block' centroid"):
        ObjectNode("block", [0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="hand node 'wrist'"):
        GraphFrame("robot", hand={"wrist": np.zeros(3)})
    with pytest.raises(ValueError, match="filed under"):
        GraphFrame("demo", {"ring": ObjectNode("block", np.zeros(3))})
    with pytest.raises(ValueError, match="anchors"):
        GraphLayout(("block",), ("ring",))
    with pytest.raises(ValueError, match="point nodes"):
        GraphFrame("demo", points={"block": np.zeros((3, 2))})
