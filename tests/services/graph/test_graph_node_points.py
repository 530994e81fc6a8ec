"""The graph service with point nodes (a task whose point edges weigh > 0): it joins the robot frame's
descriptor image and depth with its object nodes, and the state's point feature reads a tilted block
and not one moved with the hand."""

import math
from dataclasses import replace

import numpy as np
import pytest

from common.frames import frame_from_arrays
from common.graph.config import GraphConfig
from common.graph.demo import ImitationDemo
from common.graph.nodes import GraphLayout
from common.messages import DescriptorImage, Header, ObjectDetection, ObjectDetections
from common.pinhole import project
from common.robot_features import ROBOT_DIM
from common.tasks import get_task
from services.graph.config import GraphServiceConfig
from services.graph.node import GraphService, stream_keys
from tests.helpers.graph_scenes import NAMES, STAMPS, push_demo
from tests.services.graph.test_graph_node import Clock, robot

pytestmark = pytest.mark.unit

H, W, D = 120, 160, 8
K = np.array([[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]])
POSE = np.eye(4)
POSE[:3, :3] = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])  # straight down from 0.8 m
POSE[:3, 3] = [0.0, 0.0, 0.8]
RNG = np.random.default_rng(0)
LOCAL = RNG.uniform([-0.03, -0.03, -0.02], [0.03, 0.03, 0.02], (300, 3))  # a block's points about its centre
DESC = RNG.normal(size=(300, D)).astype(np.float32)


def render(centre, R=None):
    """(descriptor image, mask, depth) of the block's points at ``centre`` turned by ``R``."""
    P = LOCAL @ (np.eye(3) if R is None else R).T + centre
    uv, z = project(P, K, POSE)
    px = np.rint(uv).astype(int)
    image, mask, depth = np.zeros((H, W, D), np.float32), np.zeros((H, W), bool), np.zeros((H, W), np.float32)
    for k in np.argsort(-z):
        u, v = px[k]
        if 0 <= u < W and 0 <= v < H:
            image[v, u], mask[v, u], depth[v, u] = DESC[k], True, z[k]
    return image, mask, depth


def point_demo(task: str = "push-straight", T: int = 30) -> ImitationDemo:
    from common.graph import demo_graph
    from common.graph.attention import plan

    tracks, hand = push_demo()
    n = len(STAMPS)
    views = {"descriptors": np.zeros((n, H, W, D), np.float16), "depth": np.zeros((n, H, W), np.float32),
             "masks": np.zeros((n, 2, H, W), bool), "K": np.tile(K, (n, 1, 1)), "pose": np.tile(POSE, (n, 1, 1))}
    for t in range(n):
        image, mask, depth = render(tracks[t, 0])
        views["descriptors"][t], views["masks"][t, 0], views["depth"][t] = image, mask, depth
    frames = demo_graph.build(NAMES, STAMPS, tracks, np.zeros((n, 2), bool), hand, np.full(n, 0.02), np.ones(n, bool), [],
                              {"perception": "learned", "task": "push-straight", "seed": 3}, GraphConfig(), views)
    p = plan(NAMES, frames.tracks, frames.hand, STAMPS, T)
    weights = replace(get_task("push-straight").edge_weights, point=1.0)
    return ImitationDemo(task, "learned", 3, p, GraphLayout(NAMES, p.anchor_order(), True, ROBOT_DIM), weights,
                         GraphConfig(), "closed", None, np.full(T, 0.02), frames=frames)


def step(svc, t, stamp, centre, R=None):
    image, mask, depth = render(centre, R)
    det = ObjectDetections(header=Header(stamp, "front", 7 + t), camera="front", model="m", objects=[
        ObjectDetection(name="block", score=1.0, centroid=np.asarray(centre, float), mask=mask.astype(np.uint8)),
        ObjectDetection(name="ring", score=1.0, centroid=np.array([0.15, 0.0, 0.01]))])
    frame = frame_from_arrays(np.zeros((H, W, 3), np.uint8), depth, K, depth_scale=0.0001, camera="front", pose=POSE, stamp_ns=stamp)
    frame.header.seq = 7 + t
    desc = DescriptorImage(header=Header(stamp, "front", 7 + t), data=image.astype(np.float16), calibration=frame.calibration, model="d")
    svc.on_robot(robot(t, stamp))
    svc.on_stream("objects")(det)
    svc.on_stream("descriptors")(desc)
    svc.on_stream("frame")(frame)


def test_point_nodes_join_descriptors_and_depth_and_read_the_tilt():
    demo = point_demo()
    sent = []
    svc = GraphService(demo, GraphServiceConfig(demo="d.npz", perception="learned", n_points=30), "robot-0", sent.append, clock=Clock())
    assert set(svc.keys) == {"objects", "descriptors", "frame"} == set(stream_keys("robot-0", svc.config, points=True))
    block = demo.layout.point_blocks()[0]
    at = demo.layout.slices[block].start  # absolute in the full state
    frames = demo.frame_indices()
    t = 20  # the block is attended (it moves) here
    assert svc._active[t][demo.layout.blocks.index(block)]
    centre = demo.frames.tracks[frames[t], 0]
    step(svc, t, 1_000, centre + [0.05, 0.02, 0.0])  # where the demonstration had it, moved with the hand
    c, s = math.cos(1.0), math.sin(1.0)
    step(svc, t, 2_000, centre, np.array([[1, 0, 0], [0, c, -s], [0, s, c]]))  # tipped by 1 rad
    assert len(sent) == 2 and all(g.valid for g in sent), [g.missing for g in sent]
    moved, tipped = sent[0].state[at], sent[1].state[at]
    assert moved < 0.004 and tipped > 0.01
    assert svc.stats()["point_pairs_median"] >= 20


def test_a_demonstration_without_descriptor_views_is_refused():
    demo = point_demo()
    bare = replace(demo, frames=replace(demo.frames, views={k: v for k, v in demo.frames.views.items() if k != "descriptors"}))
    with pytest.raises(ValueError, match="point edges weigh 1.0.*descriptor images"):
        GraphService(bare, GraphServiceConfig(demo="d.npz", perception="learned"), "robot-0", lambda m: None)
