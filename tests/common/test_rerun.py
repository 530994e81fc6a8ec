"""``veg rerun``: a recording's frames through a live objects service again, one frame at a time;
``--check`` finds the same model's outputs identical and a different model's not."""

import json

import numpy as np
import pytest

from common import keys
from common.messages import CameraCalibration, Header, ObjectDetections, RawImage, RGBDFrame, encode
from common.recording.reader import read
from common.recording.sink import McapSink
from common.training import save_model
from common.rerun import RERUN, differences

RIG, CAMERA = "robot-0", "front"


def model(path, seed):
    import torch

    from services.objects.config import UNetSettings
    from services.objects.detector import UNet

    torch.manual_seed(seed)
    s = UNetSettings(n_objects=2, width=4, levels=2)
    return save_model(path, UNet(s), s, meta={"names": ["a", "b"], "depth_offset_m": {"a": 0.01, "b": 0.01}})


def frames(n=6):
    rng = np.random.default_rng(3)
    K = np.array([[60.0, 0, 40], [0, 60.0, 30], [0, 0, 1]])
    for i in range(n):
        yield RGBDFrame(header=Header(10**9 + i * 10**8, "front_optical", i), color=RawImage.of(rng.integers(0, 255, (60, 80, 3), dtype=np.uint8), "rgb8"),
                        depth=RawImage.of(np.full((60, 80), 700, np.uint16), "16UC1"), calibration=CameraCalibration.pinhole(K, 80, 60))


@pytest.fixture
def recording(tmp_path):
    """Frames and the detections the objects node made of each (in this process, the service's own logic)."""
    from services.objects.node import ObjectsNode

    m = model(tmp_path / "m.pt", 0)
    node = ObjectsNode.from_file(m, "cpu", camera=CAMERA)
    path = tmp_path / "in.mcap"
    with McapSink(path) as sink:
        for i, f in enumerate(frames()):
            t = 10**9 + i * 10**8
            sink.write(keys.camera_rgbd(RIG, CAMERA), encode(f), RGBDFrame.encoding(), t)
            det = node.process(f)
            det.header = f.header
            sink.write(keys.objects_detections(RIG, CAMERA), encode(det), ObjectDetections.encoding(), t + 1)
    return path, m


@pytest.mark.process
def test_rerun_with_the_same_model_checks_identical_and_another_model_differs(procs, tmp_path, recording):
    src, m = recording
    out = tmp_path / "out.mcap"
    r = procs.run_veg("rerun", str(src), "--services", "objects", "--objects-model", str(m), "--out", str(out), "--check", timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    assert "6 frames (robot-0: 6) through objects: 6 outputs, 0 unanswered" in r.stdout
    assert json.loads(r.stdout.strip().splitlines()[-1].split(": ", 1)[1]) == {"compared": 6, "equal": 6, "differ": 0, "missing_original": 0}
    got = list(read(out))
    assert sum(x.key.startswith(RERUN) for x in got) == 6 and sum(not x.key.startswith(RERUN) for x in got) == 12  # IN's 12 kept beside
    other = model(tmp_path / "other.pt", 1)
    r = procs.run_veg("rerun", str(src), "--services", "objects", "--objects-model", str(other), "--out", str(tmp_path / "o.mcap"), "--check",
                      timeout=300)
    assert r.returncode == 1 and "objects/front/detections frame seq" in r.stdout, r.stdout + r.stderr[-2000:]


@pytest.mark.unit
def test_rerun_refuses_before_work_and_differences_name_the_field(veg, tmp_path, recording):
    src, m = recording
    assert veg("rerun", str(src), "--services", "objects", "--out", str(tmp_path / "x.mcap")).returncode == 2  # no model
    r = veg("rerun", str(src), "--services", "juggle", "--objects-model", str(m), "--out", str(tmp_path / "x.mcap"))
    assert r.returncode == 2 and "name some of objects, hands, descriptors" in r.stderr
    r = veg("rerun", str(src), "--services", "objects", "--objects-model", str(m), "--out", str(src))
    assert r.returncode == 2 and "a new .mcap file" in r.stderr
    r = veg("rerun", str(src), "--services", "objects", "--objects-model", str(m), "--camera", "side", "--out", str(tmp_path / "x.mcap"))
    assert r.returncode == 2 and "no frames of camera 'side'" in r.stderr
    a = ObjectDetections(camera="front", infer_ms=3.0)
    b = ObjectDetections(camera="side", infer_ms=9.0)
    assert differences(a, b, 1e-5, 1e-6) == ["camera: 'front' -> 'side'"]  # timing is no result
    assert differences(np.array([1.0, 2.0]), np.array([1.0, 2.5]), 1e-5, 1e-6)[0].startswith(": 1 of 2 values differ")


@pytest.mark.process
def test_rerun_of_the_graph_joins_each_frame_with_its_recorded_robot_state_and_checks_identical(procs, tmp_path):
    """Frames, robot states, the detections and the graph states of a run as its services made them (here in
    this process, with their own logic): re-run through veg objects and veg graph, every output identical."""
    from common.messages import GraphState, RobotState
    from services.graph.config import GraphServiceConfig
    from services.graph.node import GraphService
    from services.objects.node import ObjectsNode
    from tests.helpers.graph_scenes import NAMES, demo_graph

    import torch

    from services.objects.config import UNetSettings
    from services.objects.detector import UNet

    torch.manual_seed(2)
    s = UNetSettings(n_objects=2, width=4, levels=2)
    m = save_model(tmp_path / "m.pt", UNet(s), s, meta={"names": list(NAMES), "depth_offset_m": {n: 0.01 for n in NAMES}})
    demo = demo_graph().save(tmp_path / "demo.npz")
    node = ObjectsNode.from_file(m, "cpu", camera=CAMERA)
    graphs: list = []
    graph = GraphService(demo_graph(), GraphServiceConfig(demo=str(demo), perception="learned", timeout_s=60.0), RIG, graphs.append)
    src = tmp_path / "run.mcap"
    with McapSink(src) as sink:
        for i, f in enumerate(frames()):
            t = f.header.stamp_ns
            state = RobotState(header=Header(t, "table", i), t=i, joint_positions=np.arange(7) * 0.1, ee_position=np.array([-0.2, 0.0, 0.05]),
                               ee_quaternion=np.array([1.0, 0.0, 0.0, 0.0]), gripper=0.04)
            sink.write(keys.sim_robot_state(RIG), encode(state), RobotState.encoding(), t)
            sink.write(keys.camera_rgbd(RIG, CAMERA), encode(f), RGBDFrame.encoding(), t + 1)
            det = node.process(f)
            det.header = f.header
            sink.write(keys.objects_detections(RIG, CAMERA), encode(det), ObjectDetections.encoding(), t + 2)
            graph.on_robot(state)
            graph.on_stream("objects")(det)
            (g,) = graphs[-1:]
            sink.write(keys.graph_state(RIG), encode(g), GraphState.encoding(), t + 3)
    assert len(graphs) == 6
    out = tmp_path / "out.mcap"
    r = procs.run_veg("rerun", str(src), "--services", "objects,graph", "--objects-model", str(m), "--demo", str(demo), "--out", str(out),
                      "--check", timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    assert "6 frames (robot-0: 6) through objects, graph: 12 outputs, 0 unanswered" in r.stdout
    assert json.loads(r.stdout.strip().splitlines()[-1].split(": ", 1)[1]) == {"compared": 12, "equal": 12, "differ": 0, "missing_original": 0}
    bad = procs.run_veg("rerun", str(src), "--services", "graph", "--demo", str(demo), "--out", str(tmp_path / "x.mcap"), timeout=60)
    assert bad.returncode == 2 and "add objects" in bad.stderr
