"""The per-step chain over real processes with LEARNED perception: sim (frames only) -> objects
service (a U-Net trained here on push-straight's scenes) -> graph -> the controller's GraphEnv.

The state of each step is the right step's: its robot part the simulator's reply, its object part
the objects service's detections of that very frame (same stamp and seq), close to the simulator's
ground truth (evaluation only). The demonstration is registered onto the robot scene from what the
model sees at reset, not from the simulator's poses. When the objects service goes away mid-episode,
the next step comes back invalid and the graph's log names the missing stream's key.
"""

import numpy as np
import pytest

from common import keys
from common.messages import GraphState, GroundTruth, ObjectDetections
from common.robot_features import ROBOT_DIM, robot_features
from services.controller.rollout import GraphEnv, GraphStates, InvalidStep, SimWorker, StageTimes
from tests.conftest import wait_for
from tests.helpers.objects_model import NAMES, small_push_model
from tests.helpers.sim_recording import Recording

pytestmark = [pytest.mark.process, pytest.mark.train]



@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return small_push_model(tmp_path_factory.mktemp("objects"))


def test_learned_chain_returns_the_right_steps_state_and_a_lost_objects_service_marks_the_step_invalid(bus, procs, model, tmp_path):
    from services.controller.oracle import record_groundtruth
    from services.objects.locate import perceived_start

    raw = record_groundtruth("push-straight", 0, align=False)
    start, _ = perceived_start(model, "push-straight", 0, raw.robot_variation())
    assert set(start) == set(NAMES)
    demo, turned = raw.registered(start, "learned")
    assert demo.registration["by"] == "learned" and abs(np.degrees(turned)) < 15
    demo_file = str(demo.save(tmp_path / "imitation_demo.npz"))

    procs.veg("sim", "--rig", "robot", "--substeps", "48")  # perception none: frames only
    objects = procs.veg("objects", "--rig", "robot", "--model", model)
    graph = procs.veg("graph", "--rig", "robot", "--demo", demo_file, "--perception", "learned", "--timeout-s", "1")
    dets: dict[int, ObjectDetections] = {}
    truth: dict[int, GroundTruth] = {}
    bus.subscribe(keys.objects_detections("robot", "front"), ObjectDetections, lambda m: dets.__setitem__(m.header.stamp_ns, m), mode="reliable")
    bus.subscribe(keys.sim_ground_truth("robot"), GroundTruth, lambda m: truth.__setitem__(m.header.stamp_ns, m), mode="reliable")
    states = GraphStates()
    graphs: dict[int, GraphState] = {}

    def on_state(m):
        graphs[m.header.stamp_ns] = m
        states.on_state(m)

    bus.subscribe(keys.graph_state("robot"), GraphState, on_state, mode="reliable", history=False)
    bus.wait_alive([("robot", s) for s in ("sim", "objects", "graph")], 90)
    client = Recording(SimWorker(bus.call, "robot", 60.0))
    env = GraphEnv(client, states, "robot", "push-straight", 0, demo.robot_variation(), demo.dim, 10.0, StageTimes(),
                   state_key=keys.graph_state("robot"), perception="learned")
    lay = demo.layout
    anchor = lay.anchors[0]
    other = next(n for n in NAMES if n != anchor)
    block = next(b for b in lay.blocks if b.kind == "object" and b.anchor == anchor)
    rng = np.random.default_rng(1)
    for t in range(4):
        x = env.reset(0) if t == 0 else env.step(np.r_[rng.uniform(-0.02, 0.02, 3), 0.0])
        reply = client.last
        assert reply.t == t and x.shape == (demo.dim,) and np.allclose(x[:ROBOT_DIM], robot_features(reply))
        stamp = reply.header.stamp_ns
        assert wait_for(lambda: stamp in dets and stamp in truth and stamp in graphs, timeout=30)
        d = {o.name: o for o in dets[stamp].objects}
        assert not any(o.stale for o in d.values())
        assert np.allclose(x[lay.slices[block]], d[other].centroid - d[anchor].centroid)  # this frame's detections, exactly
        g = graphs[stamp]
        assert (g.header.seq, g.header.frame_id) == (dets[stamp].header.seq, dets[stamp].header.frame_id) and g.perception == "learned"
        assert g.infer_ms == dets[stamp].infer_ms > 0
        gt = truth[stamp]
        pos = {n: gt.object_poses[gt.object_names.index(n), :3] for n in NAMES}
        assert np.linalg.norm(x[lay.slices[block]] - (pos[other] - pos[anchor])) < 0.03  # evaluation only: perception is close
    ms = env.times.summary()
    assert ms["chain_ms"]["n"] == 4 and ms["infer_ms"]["median"] > 0

    objects.terminate()  # perception stops arriving
    objects.wait(timeout=30)
    with pytest.raises(InvalidStep, match="graph state invalid, missing: objects"):
        env.step(np.zeros(4))
    graph.terminate()
    out = graph.communicate(timeout=30)[0]
    assert f"no objects message on {keys.objects_detections('robot', 'front')} within 1.0 s" in out and "step marked invalid" in out
