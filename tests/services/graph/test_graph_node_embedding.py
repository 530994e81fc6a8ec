"""The graph service with the TCN baseline's embedding joined (``veg graph --embedding 32``): the
frame's embedding appended to the state; a step without it is invalid, naming it."""

import numpy as np
import pytest

from common.messages import Embedding, Header
from services.graph.config import GraphServiceConfig
from services.graph.node import GraphService
from tests.helpers.clock import Clock
from tests.helpers.graph_scenes import demo_graph
from tests.services.graph.test_graph_node import detections, robot

pytestmark = pytest.mark.unit


def test_the_embedding_is_appended_to_the_state_and_its_absence_makes_the_step_invalid():
    sent, clock = [], Clock()
    svc = GraphService(demo_graph(), GraphServiceConfig(demo="d.npz", perception="groundtruth", timeout_s=0.5, embedding=4), "robot-0",
                       sent.append, clock=clock)
    assert svc.keys["embedding"] == "veg/robot-0/tcn/front/embedding"
    z = np.array([0.5, -0.5, 0.5, 0.5], np.float32)
    svc.on_robot(robot(0, 5_000))
    svc.on_stream("objects")(detections(5_000, 42))
    assert sent == []  # waits for the embedding too
    svc.on_stream("embedding")(Embedding(header=Header(5_000, "front_optical", 42), camera="front", z=z))
    (g,) = sent
    d = svc.demo.dim
    assert g.valid and g.state.shape == (d + 4,) and np.allclose(g.state[d:], z) and np.isfinite(g.cost)
    svc.on_robot(robot(1, 6_000))
    svc.on_stream("objects")(detections(6_000, 43))
    clock.t = 1.0
    svc.tick()
    assert not sent[1].valid and sent[1].missing == ["embedding"] and np.all(np.isnan(sent[1].state[d:]))
    svc.on_robot(robot(2, 7_000))
    svc.on_stream("objects")(detections(7_000, 44))
    svc.on_stream("embedding")(Embedding(header=Header(7_000, "front_optical", 44), camera="front", z=np.ones(3, np.float32)))
    assert not sent[2].valid and "embedding of 4 values (got 3)" in sent[2].missing
    with pytest.raises(ValueError, match="embedding -1"):
        GraphServiceConfig(demo="d.npz", embedding=-1)
