"""Live point nodes (the graph service's): the demonstration's points, kept with their descriptors,
found in a robot frame, lifted, made rigid, compared anchor-relative. A tilted can reads, a can moved
with the hand does not, the registration's turn is taken out, and the cost follows phi."""

import math

import numpy as np
import pytest

from common.graph.points import FramePoints, PointSettings, live_point_feature, sample_demo_points, turn_z
from common.pinhole import project

pytestmark = pytest.mark.unit

K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
T = np.eye(4)
T[:3, :3] = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])  # looking straight down from 0.8 m
T[:3, 3] = [0.0, 0.0, 0.8]
CENTRE = np.array([0.05, 0.0, 0.05])


def can_points(n: int, rng) -> np.ndarray:
    """Points of a solid 6 x 6 x 10 cm object around CENTRE."""
    return CENTRE + rng.uniform([-0.03, -0.03, -0.05], [0.03, 0.03, 0.05], (n, 3))


def render(points: np.ndarray, desc: np.ndarray):
    """(descriptor image, mask, depth) of points seen by the camera above (one point per pixel)."""
    uv, z = project(points, K, T)
    px = np.rint(uv).astype(int)
    image = np.zeros((240, 320, desc.shape[1]), np.float32)
    mask = np.zeros((240, 320), bool)
    depth = np.zeros((240, 320), np.float32)
    order = np.argsort(-z)  # nearer points drawn last
    for k in order:
        u, v = px[k]
        image[v, u], mask[v, u] = desc[k], True
        depth[v, u] = z[k]
    return image, mask, depth


def moved(R: np.ndarray, t: np.ndarray, P: np.ndarray, about=CENTRE) -> np.ndarray:
    return (P - about) @ R.T + about + t


def phi_of(P_demo, desc, R, t, turn=0.0, rigid=0.02):
    robot = moved(R, t, P_demo)
    image, mask, depth = render(robot, desc)
    # the demonstration keeps only points the robot frame shows (one per pixel): the others have no match
    seen, _ = project(robot, K, T)
    demo = FramePoints(P_demo, desc)
    return live_point_feature(demo, CENTRE, turn, image, mask, depth, K, T, CENTRE + t, PointSettings(40, rigid_threshold=rigid),
                              np.random.default_rng(0))


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def test_a_tilted_can_reads_and_a_translated_one_does_not():
    rng = np.random.default_rng(1)
    P = can_points(40, rng)
    desc = rng.normal(size=(40, 16)).astype(np.float32)
    still, n = phi_of(P, desc, np.eye(3), np.array([0.12, -0.05, 0.0]))
    assert n >= 20 and still < 0.003  # depth rounding (1 px ~ 2.5 mm at 0.75 m) only
    tilted, n = phi_of(P, desc, rot_x(1.2), np.array([0.12, -0.05, 0.0]))
    assert n >= 20 and tilted > 0.03  # a 1.2 rad pour tilt moves the can's points centimetres about its centre


def test_the_registration_turn_is_taken_out():
    rng = np.random.default_rng(2)
    P = can_points(40, rng)
    desc = rng.normal(size=(40, 16)).astype(np.float32)
    R = turn_z(math.radians(35))
    turned, _ = phi_of(P, desc, R, np.array([0.02, 0.03, 0.0]), turn=math.radians(35))
    ignored, _ = phi_of(P, desc, R, np.array([0.02, 0.03, 0.0]), turn=0.0)
    assert turned < 0.003 < 0.01 < ignored


def test_a_wrong_match_is_outvoted_by_the_rigid_vote():
    rng = np.random.default_rng(3)
    P = can_points(40, rng)
    desc = rng.normal(size=(40, 16)).astype(np.float32)
    swapped = desc.copy()
    swapped[[0, 1, 2, 3]] = swapped[[20, 21, 22, 23]]  # four points look like others (a symmetric twin)
    rigid, _ = phi_of(P, swapped, np.eye(3), np.array([0.1, 0.0, 0.0]))
    raw, _ = phi_of(P, swapped, np.eye(3), np.array([0.1, 0.0, 0.0]), rigid=0.0)
    assert rigid < 0.003 < raw


def test_the_point_edge_enters_the_cost():
    """Mutation check: with the point edge dropped the tilted and the translated can cost the same."""
    from common.graph.config import GraphConfig
    from common.graph.nodes import GraphFrame, GraphLayout, ObjectNode, step_cost
    from common.tasks import EdgeWeights

    layout = GraphLayout(("can", "mug"), ("can",))
    nodes = {"can": ObjectNode("can", CENTRE), "mug": ObjectNode("mug", CENTRE + [0.1, 0, 0])}
    frame, demo = GraphFrame("robot", nodes, {}), GraphFrame("demo", nodes, {})
    active = np.ones(len(layout.blocks), bool)
    w = EdgeWeights(hand=0.0, object=1.0, point=1.0)
    rng = np.random.default_rng(1)
    P = can_points(40, rng)
    desc = rng.normal(size=(40, 16)).astype(np.float32)
    costs = [step_cost(demo, frame, layout, active, w, GraphConfig(), phi={"can": phi_of(P, desc, R, np.zeros(3))[0]}).value
             for R in (np.eye(3), rot_x(1.2))]
    assert costs[1] > costs[0] + 0.02


def test_demo_points_are_sampled_on_each_mask_with_their_descriptors():
    rng = np.random.default_rng(4)
    P = can_points(60, rng)
    desc = rng.normal(size=(60, 8)).astype(np.float32)
    image, mask, depth = render(P, desc)
    views = {"descriptors": image[None].astype(np.float16), "depth": depth[None], "masks": mask[None, None], "K": K[None], "pose": T[None]}
    rows = sample_demo_points(views, ("can",), 20, seed=0)
    fp = rows[0]["can"]
    assert fp.points.shape == (20, 3) and fp.desc.shape == (20, 8)
    # each sampled point is one of the rendered ones, with that point's descriptor
    near = np.linalg.norm(fp.points[:, None] - P[None], axis=2).argmin(1)
    assert np.abs(fp.points - P[near]).max() < 0.004
    assert np.abs(fp.desc - desc[near]).max() < 0.01
    with pytest.raises(ValueError, match="no 'descriptors' views"):
        sample_demo_points({k: v for k, v in views.items() if k != "descriptors"}, ("can",), 20)
