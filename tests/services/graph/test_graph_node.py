"""The graph service without a bus: joining a step's inputs by the frame's header, the state it
publishes (the oracle harness's, from the same nodes), invalid steps named, the demo file, flags."""

import logging

import numpy as np
import pytest

from common import keys
from common.messages import GraphState, Header, ObjectDetection, ObjectDetections, RobotState, decode, encode
from common.robot_features import ROBOT_DIM, robot_features
from common.tasks import get_task
from services.graph.config import GraphServiceConfig
from common.graph.demo import ImitationDemo
from services.graph.join import StepJoiner
from common.graph.nodes import ObjectNode
from services.graph.node import GraphService
from common.graph.state import full_state, robot_frame
from tests.helpers.graph_scenes import NAMES, demo_graph
from tests.helpers.clock import Clock

pytestmark = pytest.mark.unit




def robot(t: int, stamp: int, x: float = 0.0) -> RobotState:
    return RobotState(header=Header(stamp, "table", 100 + t), t=t, joint_positions=np.arange(7) * 0.1,
                      ee_position=np.array([-0.2 + x, 0.0, 0.05]), ee_quaternion=np.array([1.0, 0.0, 0.0, 0.0]), gripper=0.0)


def detections(stamp: int, seq: int, names=NAMES) -> ObjectDetections:
    pos = {"block": [-0.1, 0.0, 0.02], "ring": [0.15, 0.0, 0.01]}
    return ObjectDetections(header=Header(stamp, "front_optical", seq), camera="front", model="groundtruth",
                            objects=[ObjectDetection(name=n, score=1.0, centroid=np.array(pos[n])) for n in names])


def service(perception="groundtruth", timeout_s=0.5):
    sent, clock = [], Clock()
    svc = GraphService(demo_graph(), GraphServiceConfig(demo="d.npz", perception=perception, timeout_s=timeout_s), "robot-0",
                       sent.append, clock=clock)
    return svc, sent, clock


def test_a_step_is_published_with_the_frames_header_and_the_oracle_harness_state():
    svc, sent, clock = service()
    svc.on_robot(robot(0, 5_000))
    assert sent == []  # waits for the frame's object nodes
    clock.t = 0.1
    svc.on_stream("objects")(detections(5_000, 42))
    assert len(sent) == 1
    g = sent[0]
    assert (g.header.stamp_ns, g.header.seq, g.header.frame_id) == (5_000, 42, "front_optical")  # the source frame's
    assert g.valid and g.missing == [] and (g.episode, g.step) == (5_000, 0) and g.perception == "groundtruth"
    demo = svc.demo
    objs = {o.name: ObjectNode(o.name, o.centroid) for o in detections(5_000, 42).objects}
    want = full_state(robot_features(robot(0, 5_000)), robot_frame(objs, robot(0, 5_000)), demo.layout,
                      {b.anchor: 0.0 for b in demo.layout.point_blocks()})
    assert np.allclose(g.state, want) and g.state.shape == (demo.dim,)
    assert np.isfinite(g.cost) and np.isclose(g.cost, np.nansum(g.cost_terms)) and abs(g.wait_ms - 100.0) < 1e-6
    assert decode(encode(g), GraphState).step == 0  # a wire message
    # the next step of the same episode: episode stays the reset's stamp
    svc.on_stream("objects")(detections(6_000, 43))
    svc.on_robot(robot(1, 6_000, x=0.01))
    assert [(m.episode, m.step) for m in sent] == [(5_000, 0), (5_000, 1)]
    assert not np.allclose(sent[1].state[7:10], sent[0].state[7:10])


def test_a_step_carries_the_graph_as_drawn_nodes_kinds_and_the_attended_edges():
    svc, sent, clock = service()
    svc.on_robot(robot(0, 5_000))
    svc.on_stream("objects")(detections(5_000, 42))
    g = decode(encode(sent[0]), GraphState)
    demo = svc.demo
    assert g.node_names == list(demo.plan.names) + ["left_tip", "right_tip", "centre"]
    row = demo.plan.anchors[0]
    assert g.node_kinds[:len(row)] == ["anchor" if a else "object" for a in row] and g.node_kinds[len(row):] == ["hand"] * 3
    assert np.allclose(g.nodes[g.node_names.index("block")], [-0.1, 0.0, 0.02])
    assert np.allclose(g.nodes[g.node_names.index("centre")], robot(0, 5_000).ee_position, atol=0.05)  # forward kinematics, near the flange
    # every attended edge joins the step's anchor to another node, and there is one per counted vector term
    anchors = {i for i, k in enumerate(g.node_kinds) if k == "anchor"}
    assert len(g.edges) > 0 and all(int(a) in anchors and int(b) != int(a) for a, b in g.edges)
    counted = [n for n, v in zip(g.term_names, g.cost_terms) if np.isfinite(v) and not n.startswith("point")]
    assert len(g.term_names) == len(g.cost_terms) and len(counted) <= len(g.edges)
    with pytest.raises(ValueError, match="node indices"):
        GraphState(node_names=["a"], node_kinds=["object"], nodes=np.zeros((1, 3)), edges=np.array([[0, 1]])).validate()


def test_a_step_whose_perception_never_arrives_is_invalid_and_named(caplog):
    svc, sent, clock = service(perception="learned", timeout_s=0.5)
    with caplog.at_level(logging.WARNING, logger="veg.graph"):
        svc.on_robot(robot(0, 7_000))
        clock.t = 0.4
        svc.tick()
        assert sent == []  # within the timeout: still waiting
        clock.t = 0.6
        svc.tick()
    assert len(sent) == 1 and not sent[0].valid and sent[0].missing == ["objects"]
    assert np.all(np.isfinite(sent[0].state[:ROBOT_DIM])) and np.all(np.isnan(sent[0].state[ROBOT_DIM:-1]))
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and keys.objects_detections("robot-0", "front") in lines[0] and "step 0" in lines[0]
    # a late result for that step is counted, not published again
    svc.on_stream("objects")(detections(7_000, 1))
    assert len(sent) == 1 and svc.joiner.stats.late == 1


def test_a_non_finite_robot_state_is_refused_counted_and_the_service_goes_on(caplog):
    """One inf in a RobotState killed the ticker thread (ValueError deep in the gripper pose): now it
    is refused where it enters, and the next state is joined as usual."""
    svc, sent, clock = service()
    bad = robot(0, 5_000)
    bad.ee_position = np.array([np.inf, 0.0, 0.05])
    with caplog.at_level(logging.WARNING, logger="veg.graph"):
        svc.on_robot(bad)
        svc.on_stream("objects")(detections(5_000, 42))
        svc.tick()
    assert sent == [] and svc.stats()["rejected"] == 1
    assert any("non-finite ee_position" in r.getMessage() for r in caplog.records)
    svc.on_robot(robot(1, 6_000))
    svc.on_stream("objects")(detections(6_000, 43))
    assert len(sent) == 1 and sent[0].valid and sent[0].step == 1


def test_an_undetected_object_marks_the_step_invalid_naming_it():
    svc, sent, _ = service()
    svc.on_robot(robot(0, 1_000))
    svc.on_stream("objects")(detections(1_000, 0, names=("block",)))
    assert len(sent) == 1 and not sent[0].valid and sent[0].missing == ["object ring"]


def test_a_stale_object_from_the_previous_episode_is_not_this_episodes_node():
    """The detector keeps a missed object's last known location (stale), across resets too: at a reset
    that location is the previous episode's, so the step is invalid; within an episode a stale node counts."""
    svc, sent, _ = service()

    def frame(stamp, seq, t, stale=()):
        d = detections(stamp, seq)
        for o in d.objects:
            o.stale = o.name in stale
        svc.on_robot(robot(t, stamp))
        svc.on_stream("objects")(d)
        return sent[-1]

    assert frame(1_000, 0, 0).valid
    assert frame(2_000, 1, 1, stale=("ring",)).valid  # missed in this episode: its last location, flagged, counts
    g = frame(3_000, 2, 0, stale=("ring",))  # a new episode whose frames never saw the ring
    assert not g.valid and g.missing == ["object ring"] and g.episode == 3_000
    assert frame(4_000, 3, 1).valid and frame(5_000, 4, 2, stale=("ring",)).valid  # seen fresh in this episode at t=1


def test_a_block_hidden_in_the_closed_gripper_moves_with_it_in_the_published_state():
    """The held block, stale while the fingers hide it, is placed with the grip point (common/graph/carry.py);
    with --no-carry it stays where it was seen last."""
    for carry in (True, False):
        sent, clock = [], Clock()
        svc = GraphService(demo_graph(), GraphServiceConfig(demo="d.npz", perception="groundtruth", timeout_s=0.5, carry=carry),
                           "robot-0", sent.append, clock=clock)

        def step(t, grip, stale, svc=svc, sent=sent):
            d = detections(1_000 + t, t)
            for o in d.objects:
                o.stale = o.name in stale
            r = robot(t, 1_000 + t)
            r.ee_position, r.gripper = np.array(grip, float), 0.054  # closed on something
            svc.on_robot(r)
            svc.on_stream("objects")(d)
            return sent[-1]

        step(0, [-0.1, 0.0, 0.03], ())  # the block seen 1 cm below the grip point
        g = step(1, [0.0, 0.0, 0.10], ("block",))  # lifted 7 cm and carried 10 cm, hidden
        i = g.node_names.index("block")
        want = [0.0, 0.0, 0.09] if carry else [-0.1, 0.0, 0.02]
        assert g.valid and np.allclose(g.nodes[i], want), (carry, g.nodes[i])
        assert svc.stats()["carried"] == (1 if carry else 0)


def test_joiner_keeps_order_checks_the_frame_and_drops_orphans():
    j = StepJoiner(("objects", "descriptors"), timeout_s=1.0)
    j.add_robot(robot(0, 10), 0.0)
    j.add_robot(robot(1, 20), 0.0)
    j.add("objects", detections(20, 2), 0.0)
    j.add("descriptors", detections(20, 2), 0.0)
    assert j.pop(0.5) == []  # step 1 is complete but waits behind step 0
    j.add("objects", detections(10, 1), 0.6)
    j.add("descriptors", detections(10, 9), 0.6)  # another frame's result under step 0's stamp: a mismatch
    assert j.stats.mismatched == 1
    out = j.pop(1.5)
    assert [(s.robot.t, s.missing) for s in out] == [(0, ["descriptors"]), (1, [])]
    j.add("objects", detections(30, 3), 2.0)  # no robot state ever comes for it
    assert j.pop(5.9) == [] and j.stats.orphans == 0
    assert j.pop(6.1) == [] and j.stats.orphans == 1 and not j.pending


def test_demo_graph_file_round_trips_and_bad_files_are_named(tmp_path):
    d = demo_graph()
    back = ImitationDemo.load(d.save(tmp_path / "d.npz"))
    assert back.layout == d.layout and back.weights == d.weights and back.config == d.config and back.yaw == d.yaw
    assert np.array_equal(back.plan.objects, d.plan.objects) and np.array_equal(back.plan.anchors, d.plan.anchors)
    assert back.robot_variation({"clutter": 1}) == {"clutter": 1, "robot_gripper": "closed", "robot_yaw": 0.1}
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="bad.npz: not a veg.demonstration file"):
        ImitationDemo.load(tmp_path / "bad.npz")
    with pytest.raises(OSError, match="no such file"):
        ImitationDemo.load(tmp_path / "none.npz")


def test_service_refuses_what_it_cannot_build():
    with pytest.raises(ValueError, match="robot rigs"):
        GraphService(demo_graph(), GraphServiceConfig(demo="d.npz"), "demo", lambda m: None)
    d = demo_graph()
    from dataclasses import replace
    with pytest.raises(ValueError, match="point edges weigh 1.0"):
        GraphService(replace(d, weights=replace(d.weights, point=1.0)), GraphServiceConfig(demo="d.npz"), "robot", lambda m: None)


def test_bad_graph_flags_exit_2(veg, tmp_path):
    path = demo_graph().save(tmp_path / "d.npz")
    for argv, said in ((["--demo", str(path), "--timeout-s", "0"], "timeout_s 0.0"),
                       (["--demo", str(tmp_path / "x.npz")], "no such file"),
                       ([], "name the demonstration graph file"),
                       (["--demo", str(path), "--perception", "oracle"], "invalid choice"),
                       (["--demo", str(path), "--rig", "demo"], "robot rigs")):
        r = veg("graph", *argv)
        assert r.returncode == 2 and said in r.stderr, (argv, r.stderr)


def test_a_parsed_demonstration_file_is_read_as_the_imitation_demo(tmp_path):
    """veg demo parse's file (the demonstration with its frames) is accepted by --demo: resampled to the episode, its layout
    after the robot features, gripper and yaw cloned from the pinch, its perception kept."""
    from common.graph import demo_graph
    from common.graph.config import GraphConfig
    from tests.helpers.graph_scenes import STAMPS, push_demo

    tracks, hand = push_demo()
    n = len(STAMPS)
    dg = demo_graph.build(NAMES, STAMPS, tracks, np.zeros((n, 2), bool), hand, np.full(n, 0.02), np.ones(n, bool), [],
                          {"perception": "learned", "task": "push-straight", "seed": 3}, GraphConfig())
    d = ImitationDemo.load(ImitationDemo.from_frames(dg).save(tmp_path / "parsed.npz"))
    assert d.perception == "learned" and d.seed == 3 and d.T == 30 and d.layout.start == ROBOT_DIM
    p = dg.plan(30)
    assert np.array_equal(d.plan.objects, p.objects) and d.layout == dg.layout(p, ROBOT_DIM)
    assert d.gripper == "closed" and d.yaw is not None and d.weights == get_task("push-straight").edge_weights
    svc = GraphService(d, GraphServiceConfig(demo="parsed.npz"), "robot", lambda m: None)  # the service takes it
    assert set(svc.keys) == {"objects"}
