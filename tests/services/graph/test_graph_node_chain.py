"""The per-step chain over real processes: sim step -> frame -> perception -> graph -> controller.

A simulator with ground-truth perception (named oracle) and a graph service on rig ``robot``, whose
states are those of the in-process oracle harness (``services.controller.oracle.OracleGraphEnv``); a
simulator without perception and a graph service waiting for the objects service that never runs
on rig ``robot-1``. The controller's GraphEnv, in this process, gets the state of the right step
(the robot part is the reply's, the graph part the ground truth's at that very stamp), and a step
whose perception never arrives comes back invalid, the graph's log naming the missing stream.
"""

import numpy as np
import pytest

from common import keys
from common.messages import GraphState, GroundTruth, ObjectDetections
from common.robot_features import ROBOT_DIM, robot_features
from services.controller.rollout import GraphEnv, GraphStates, InvalidStep, SimWorker, StageTimes
from tests.conftest import wait_for
from tests.helpers.sim_recording import Recording

pytestmark = pytest.mark.process


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    from services.controller.oracle import record_groundtruth

    return str(record_groundtruth("push-straight", 0).save(tmp_path_factory.mktemp("demo") / "imitation_demo.npz"))


def _oracle_states(demo, actions):
    from services.controller.oracle import OracleGraphEnv
    from services.sim.api import SimConfig, SimNode

    with SimNode(SimConfig(substeps=48)) as node:
        env = OracleGraphEnv(node, demo, 0)
        return [env.reset(0)] + [env.step(u) for u in actions]


def _env(bus, rig, demo, timeout_s):
    states = GraphStates()
    bus.subscribe(keys.graph_state(rig), GraphState, states.on_state, mode="reliable", history=False)
    client = Recording(SimWorker(bus.call, rig, 60.0))
    return GraphEnv(client, states, rig, "push-straight", 0, demo.robot_variation(), demo.dim, timeout_s, StageTimes(),
                    state_key=keys.graph_state(rig)), client


def test_chain_returns_the_state_of_the_right_step_and_marks_missing_perception_invalid(bus, procs, demo_file):
    from common.graph.demo import ImitationDemo

    demo = ImitationDemo.load(demo_file)
    procs.veg("sim", "--rig", "robot", "--perception", "groundtruth", "--substeps", "48")
    procs.veg("graph", "--rig", "robot", "--demo", demo_file, "--perception", "groundtruth")
    procs.veg("sim", "--rig", "robot-1", "--substeps", "48")
    blind = procs.veg("graph", "--rig", "robot-1", "--demo", demo_file, "--perception", "learned", "--timeout-s", "0.5")
    truth: dict[int, GroundTruth] = {}
    bus.subscribe(keys.sim_ground_truth("robot"), GroundTruth, lambda m: truth.__setitem__(m.header.stamp_ns, m), mode="reliable")
    # the frames' headers, as the sim's ground-truth perception copied them (tests/services/sim: == the frame's); the
    # frames themselves go best effort under load (dropped for a congested subscriber), their node messages keep a history
    frames: dict[int, ObjectDetections] = {}
    graphs: dict[int, GraphState] = {}
    bus.subscribe(keys.groundtruth_objects("robot", "front"), ObjectDetections, lambda m: frames.__setitem__(m.header.stamp_ns, m),
                  mode="reliable")
    bus.subscribe(keys.graph_state("robot"), GraphState, lambda m: graphs.__setitem__(m.step, m), mode="reliable")
    bus.wait_alive([(r, s) for r in ("robot", "robot-1") for s in ("sim", "graph")], 90)

    env, client = _env(bus, "robot", demo, timeout_s=10.0)
    block, ring = demo.layout.objects
    rng = np.random.default_rng(0)
    actions = [np.r_[rng.uniform(-0.02, 0.02, 3), 0.0] for _ in range(3)]
    oracle = _oracle_states(demo, actions)  # the in-process oracle harness, same scene and actions
    for t in range(4):
        x = env.reset(0) if t == 0 else env.step(actions[t - 1])
        assert np.allclose(x, oracle[t], atol=1e-9)  # the bus chain's state is the harness's
        reply = client.last
        assert reply.t == t and env.episode == (reply.header.stamp_ns if t == 0 else env.episode)
        assert x.shape == (demo.dim,) and np.allclose(x[:ROBOT_DIM], robot_features(reply))  # this step's robot, not another's
        assert wait_for(lambda: reply.header.stamp_ns in truth, timeout=30)  # our own subscription may deliver it a little later
        gt = truth[reply.header.stamp_ns]  # the ground truth published with that step
        pos = {n: gt.object_poses[gt.object_names.index(n), :3] for n in (block, ring)}
        anchor = demo.layout.anchors[0]
        other = ring if anchor == block else block
        s = demo.layout.slices[next(b for b in demo.layout.blocks if b.kind == "object" and b.anchor == anchor)]
        assert np.allclose(x[s], pos[other] - pos[anchor])
    assert env.times.summary()["chain_ms"]["n"] == 4
    assert wait_for(lambda: len(graphs) == 4 and all(g.header.stamp_ns in frames for g in graphs.values()), timeout=30), \
        (sorted(graphs), len(frames))
    for g in graphs.values():  # published with the source frame's header
        f = frames[g.header.stamp_ns].header
        assert (g.header.seq, g.header.frame_id) == (f.seq, f.frame_id) and f.frame_id != "table" and g.perception == "groundtruth"

    blind_env, _ = _env(bus, "robot-1", demo, timeout_s=10.0)
    with pytest.raises(InvalidStep, match="step 0: graph state invalid, missing: objects"):
        blind_env.reset(0)
    blind.terminate()
    out = blind.communicate(timeout=30)[0]
    assert f"no objects message on {keys.objects_detections('robot-1', 'front')} within 0.5 s" in out and "step marked invalid" in out
