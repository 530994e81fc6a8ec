"""final_rollout.png's robot row: per step the frame, the detections of that frame, the gripper's nodes and the
graph's cost, read from a run's recording (services/controller/sheet.py)."""

import numpy as np
import pytest

from common import keys
from common.messages import (CameraCalibration, Episode, GraphState, Header, ObjectDetection, ObjectDetections, RawImage,
                             RGBDFrame, RobotState, encode)
from common.recording.sink import McapSink
from services.controller.sheet import robot_steps, rollout_sheet

pytestmark = pytest.mark.unit

RIG, CAM, W, H = "robot-0", "front", 320, 240


def _calibration() -> CameraCalibration:
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking straight down from 1 m
    pose[2, 3] = 1.0
    return CameraCalibration.pinhole(np.array([[300.0, 0, W / 2], [0, 300.0, H / 2], [0, 0, 1]]), W, H, pose)


def _recording(path, late_last: bool = True):
    """Two episodes of 3 steps; episode 1's last detections arrive after its end marker, as they do."""
    cal = _calibration()
    recs = []

    def put(key, msg):
        recs.append((key, encode(msg), type(msg).encoding()))

    for ep in range(2):
        put(keys.sim_episode(RIG), Episode(header=Header(ep * 10**9), event="reset", task="push-straight"))
        later = []
        for t in range(3):
            stamp = ep * 10**9 + 1000 + t
            put(keys.sim_robot_state(RIG), RobotState(header=Header(stamp), t=t, ee_position=np.array([0.05 * t, 0.0, 0.1]),
                                                      gripper=0.04))
            rgb = np.full((H, W, 3), 120, np.uint8)
            put(keys.camera_rgbd(RIG, CAM), RGBDFrame(header=Header(stamp), color=RawImage(W, H, "rgb8", W * 3, rgb),
                                                      depth=RawImage(W, H, "16UC1", W * 2, np.zeros((H, W), np.uint16)),
                                                      calibration=cal))
            det = ObjectDetections(header=Header(stamp), camera=CAM, objects=[
                ObjectDetection("yellow_octagon", 0.9, np.array([0.1 + ep, 0.0, 0.02])),
                ObjectDetection("purple_ring", 0.9, np.array([-0.1, 0.05, 0.01]))])
            (later if (late_last and t == 2) else recs).append((keys.objects_detections(RIG, CAM), encode(det), ObjectDetections.encoding()))
            put(keys.graph_state(RIG), GraphState(header=Header(stamp), step=t, cost=0.1 * (t + 1), valid=True))
        put(keys.sim_episode(RIG), Episode(header=Header(ep * 10**9 + 5000), event="end", task="push-straight"))
        recs += later
    with McapSink(path) as sink:
        for i, (key, payload, enc) in enumerate(recs):
            sink.write(key, payload, enc, 10**9 + i)
    return path


def test_each_step_carries_its_frames_detections_gripper_and_cost(tmp_path):
    steps = robot_steps(_recording(tmp_path / "r.mcap"), RIG, CAM)
    assert len(steps) == 3  # the first episode only
    for t, s in enumerate(steps):
        assert {"yellow_octagon", "purple_ring", "left_tip", "right_tip", "centre"} <= set(s.nodes), (t, s.nodes)
        assert np.allclose(s.nodes["centre"], [0.05 * t, 0.0, 0.1]) and np.isclose(s.cost, 0.1 * (t + 1))
        assert np.allclose(s.nodes["yellow_octagon"], [0.1, 0.0, 0.02])  # episode 1's, not episode 2's
    # the fingers 4 cm apart about the centre
    assert np.isclose(np.linalg.norm(steps[0].nodes["left_tip"] - steps[0].nodes["right_tip"]), 0.04)


def test_the_sheet_is_drawn_from_the_recording_alone_and_none_without_frames(tmp_path):
    import cv2

    png = rollout_sheet(_recording(tmp_path / "r.mcap"), RIG, tmp_path / "s.png", None, CAM)
    img = cv2.imread(str(png))
    assert img.shape == (H, 3 * W, 3)  # three steps, one row: no demonstration given
    # the block's node is drawn where the camera sees (0.1, 0, 0.02): 300 * 0.1 / 0.98 px right of the centre
    u, v = int(round(W / 2 + 300 * 0.1 / 0.98)), H // 2
    assert tuple(img[v, u]) != (120, 120, 120)
    with McapSink(tmp_path / "empty.mcap"):
        pass
    assert rollout_sheet(tmp_path / "empty.mcap", RIG, tmp_path / "e.png", None, CAM) is None
