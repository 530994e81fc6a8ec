"""The sim service: in-process procedures, and reset/step between two real processes over Zenoh."""

import time

import numpy as np
import pytest

from common import keys
from common.bus import RemoteError
from common.messages import Action, Empty, EpisodeStatus, GroundTruth, HandState, RenderRequest, ResetRequest, RGBDFrame, RobotState, StepRequest, encode
from services.sim.service import SimService, SimServiceConfig
from tests.conftest import wait_for


@pytest.mark.unit
@pytest.mark.slow
def test_service_publishes_state_frames_and_ground_truth_before_replying(node):
    sent = []
    svc = SimService(node, SimServiceConfig(rig="robot", cameras=("front",)), lambda k, m: sent.append((k, m)))
    state = svc.reset(ResetRequest(task="push-straight", seed=1))
    assert isinstance(state, RobotState) and state.t == 0
    got = {k: m for k, m in sent}
    assert isinstance(got[keys.camera_rgbd("robot", "front")], RGBDFrame)
    assert isinstance(got[keys.sim_ground_truth("robot")], GroundTruth)
    frame = got[keys.camera_rgbd("robot", "front")]
    assert frame.depth.encoding == "16UC1" and frame.depth_scale == 0.001
    valid = frame.depth_m()[frame.depth.data > 0]
    assert 0.2 < float(np.median(valid)) < 2.0  # the table is tens of centimetres away
    sent.clear()
    s1 = svc.step(StepRequest(u=np.array([1.0, 0.0, 0.0, 0.0])))
    assert s1.t == 1 and s1.clamped  # 1 m in one step is far beyond the limit
    assert [k for k, _ in sent][0] == keys.sim_robot_state("robot")
    with pytest.raises(ValueError, match="demo_step is for the demo rig"):
        svc.demo_step(Empty())
    with pytest.raises(ValueError, match="unknown camera 'top'"):
        svc.render(RenderRequest(camera="top"))


@pytest.mark.unit
@pytest.mark.slow
def test_demo_rig_steps_the_hand(node):
    sent = []
    svc = SimService(node, SimServiceConfig(rig="demo", cameras=("front",)), lambda k, m: sent.append((k, m)))
    h = svc.reset(ResetRequest(task="push-straight", seed=0))
    assert isinstance(h, HandState) and "wrist" in h.keypoint_names
    h1 = svc.demo_step(Empty())
    assert h1.t == 1
    assert keys.camera_rgbd("demo", "front") in [k for k, _ in sent]
    with pytest.raises(ValueError, match="step is for robot rigs"):
        svc.step(StepRequest())


@pytest.mark.unit
@pytest.mark.slow
def test_status_says_what_was_published_on_each_key(node):
    sent = []
    svc = SimService(node, SimServiceConfig(rig="demo", cameras=("front",)), lambda k, m: sent.append((k, m)))
    svc.reset(ResetRequest(task="push-straight", seed=0))
    svc.demo_step(Empty())
    published = svc.status(Empty()).published
    assert published == {k: [x for x, _ in sent].count(k) for k, _ in sent}
    assert published[keys.camera_rgbd("demo", "front")] == 2 and published[keys.sim_episode("demo")] == 1


@pytest.mark.unit
@pytest.mark.slow
def test_bad_variation_is_named(node):
    svc = SimService(node, SimServiceConfig(), lambda k, m: None)
    with pytest.raises(ValueError, match="clutter"):
        svc.reset(ResetRequest(task="push-straight", seed=0, variation={"clutter": 99}))


@pytest.mark.process
def test_reset_and_step_over_zenoh_between_processes(bus, procs):
    sim = procs.veg("sim", "--rig", "robot", "--substeps", "48")
    frames, states = [], []
    bus.subscribe(keys.camera_rgbd("robot", "front"), RGBDFrame, frames.append, mode="reliable")
    bus.subscribe(keys.sim_robot_state("robot"), RobotState, states.append, mode="reliable")
    ready = lambda: any(t.service == "sim" for t in bus.alive("robot"))  # noqa: E731
    assert wait_for(ready, timeout=60), sim.stdout.read() if sim.poll() is not None else "sim did not come up"
    s0 = bus.call(keys.rpc("robot", "sim", "reset"), ResetRequest(task="push-straight", seed=4), RobotState, timeout=60)
    s1 = bus.call(keys.rpc("robot", "sim", "step"), StepRequest(u=np.array([0.01, 0.0, 0.0, 0.0])), RobotState, timeout=30)
    assert s1.t == 1 and s1.ee_position[0] - s0.ee_position[0] == pytest.approx(0.01, abs=0.004)
    with pytest.raises(RemoteError, match="non-finite"):
        bus.call(keys.rpc("robot", "sim", "step"), StepRequest(u=np.array([np.nan, 0, 0, 0])), RobotState, timeout=30)
    with pytest.raises(RemoteError, match="unknown task"):
        bus.call(keys.rpc("robot", "sim", "reset"), ResetRequest(task="juggle"), RobotState, timeout=30)
    # A garbage payload on the action stream is counted and dropped; the service goes on.
    bus.session.put(keys.sim_action("robot"), b"\x00garbage", encoding=Action.encoding())
    bus.session.put(keys.sim_action("robot"), encode(Action(u=np.zeros(4))), encoding=Action.encoding())  # unstamped: not applied
    from common.messages import Header

    bus.session.put(keys.sim_action("robot"), encode(Action(header=Header.now(), u=np.zeros(4))), encoding=Action.encoding())
    assert wait_for(lambda: any(s.t == 2 for s in states), timeout=30)
    status = bus.call(keys.rpc("robot", "sim", "status"), Empty(), EpisodeStatus, timeout=30)
    assert status.t == 2 and status.task == "push-straight" and "front" in status.cameras
    assert wait_for(lambda: len(frames) >= 3, timeout=10)
    assert frames[0].calibration.K[0, 0] > 100 and frames[0].color.width == 320
    sim.terminate()
    out, _ = sim.communicate(timeout=30)
    assert sim.returncode == 0, out
    assert "dropped a malformed message" in out and "veg.Action" in out and "action not applied: not stamped" in out


@pytest.mark.unit
def test_bad_sim_flags_fail_before_work(veg):
    r = veg("sim", "--width", "333")
    assert r.returncode == 2 and "width x height" in r.stderr
    r = veg("sim", "--cameras", "Front")
    assert r.returncode == 2 and "camera" in r.stderr


@pytest.mark.unit
@pytest.mark.slow
def test_steps_outside_an_episode_are_refused_by_name(node):
    from services.sim.config import SimConfig
    from services.sim.node import SimNode
    from services.sim.service import EpisodeOver, NoEpisode

    # A fresh node (no episode yet); the refusals are bookkeeping, not physics: 8 sub-steps a step.
    fresh = SimNode(SimConfig(substeps=8))
    try:
        svc = SimService(fresh, SimServiceConfig(publish_frames=False), lambda k, m: None)
        with pytest.raises(NoEpisode, match="reset first"):
            svc.step(StepRequest())
        with pytest.raises(NoEpisode):
            svc.render(RenderRequest())
        svc.reset(ResetRequest(task="pour", seed=0))
        for _ in range(20):
            svc.step(StepRequest())
        with pytest.raises(EpisodeOver, match="after 20 steps"):
            svc.step(StepRequest())
    finally:
        fresh.close()


@pytest.mark.unit
@pytest.mark.slow
def test_ground_truth_carries_aperture_grasp_and_fingertips(node) -> None:
    from services.sim.service import ground_truth_message

    node.reset("stack-simple", 0)  # starts with the block in the gripper
    gt = ground_truth_message(node.ground_truth(), 1)
    assert gt.keypoint_names == ["ee", "left_fingertip", "right_fingertip"]
    ee, left, right = gt.keypoints
    opening = node.scene.robot.finger_opening()
    assert gt.aperture == pytest.approx(opening) and gt.grasped and gt.grasping == "yellow_octagon"
    assert np.linalg.norm(left - right) == pytest.approx(opening, abs=0.002)  # the tips sit on the finger pads
    assert 0.005 < ee[2] - (left[2] + right[2]) / 2 < 0.02  # tips just below the grasp target (pointing down)
    node.reset("push-straight", 0)
    gt = ground_truth_message(node.ground_truth(), 1)
    assert not gt.grasped and gt.grasping == "" and gt.aperture > 0.07
    node.reset("stack-simple", 0, rig="demo")
    gt = ground_truth_message(node.ground_truth(), 1)
    assert gt.grasped and gt.grasping == "yellow_octagon" and 0.06 < gt.aperture < 0.075
    assert "thumb_tip" in gt.keypoint_names
    from common.messages import decode

    assert decode(encode(gt), GroundTruth).grasping == "yellow_octagon"


@pytest.mark.unit
@pytest.mark.slow
def test_demo_rig_renders_within_steps_at_camera_rate(node):
    """fps=25: nine frames inside each 0.4 s step plus the step-aligned one, stamped in simulated time."""
    from common.messages import Episode
    from services.sim.node import frame_substeps

    assert frame_substeps(0, 25, 96) == [10, 19, 29, 38, 48, 58, 67, 77, 86]
    assert frame_substeps(2, 25, 100) == [10, 20, 30, 40, 50, 60, 70, 80, 90]
    assert frame_substeps(0, 0.5, 96) == []  # slower than one frame per step: only the step-aligned ones
    sent = []
    svc = SimService(node, SimServiceConfig(rig="demo", cameras=("front",), fps=25.0), lambda k, m: sent.append((k, m)))
    svc.reset(ResetRequest(task="push-straight", seed=0))
    svc.demo_step(Empty())
    svc.demo_step(Empty())
    reset = next(m for k, m in sent if isinstance(m, Episode))
    assert reset.fps == 25.0 and reset.step_s == pytest.approx(0.4)
    frames = [m for k, m in sent if k == keys.camera_rgbd("demo", "front")]
    rel = np.array([f.header.stamp_ns - reset.header.stamp_ns for f in frames])
    assert len(frames) == 1 + 2 * 10 and np.all(np.diff(rel) > 0)
    aligned = np.flatnonzero(rel % 400_000_000 == 0)
    assert aligned.tolist() == [0, 10, 20]  # the step-aligned frames: reset, after step 1, after step 2
    assert np.all(np.abs(np.diff(rel) - 40e6) < 3e6)  # 25 fps, to the nearest 240 Hz sub-step
    assert not np.array_equal(frames[1].color.data, frames[0].color.data)  # the hand moved in between
    with pytest.raises(ValueError, match="demo rig"):
        SimServiceConfig(rig="robot", fps=25.0)
    with pytest.raises(ValueError, match="fps"):
        SimServiceConfig(rig="demo", fps=-1.0)


@pytest.mark.unit
@pytest.mark.slow
def test_groundtruth_perception_publishes_node_messages_with_the_frames_header(node):
    """--perception groundtruth (named oracle): each frame is followed by its object nodes (and, on the
    demo rig, the hand's) carrying the frame's own header; frames are numbered per camera."""
    from common.messages import HandKeypoints, ObjectDetections

    sent = []
    svc = SimService(node, SimServiceConfig(rig="robot-1", perception="groundtruth"), lambda k, m: sent.append((k, m)))
    svc.reset(ResetRequest(task="push-straight", seed=0))
    svc.step(StepRequest(u=np.array([0.01, 0.0, 0.0, 0.0])))
    frames = [m for k, m in sent if k == keys.camera_rgbd("robot-1", "front")]
    dets = [m for k, m in sent if k == keys.groundtruth_objects("robot-1", "front")]
    assert [f.header.seq for f in frames] == [0, 1] and len(dets) == 2
    for f, d in zip(frames, dets):
        assert isinstance(d, ObjectDetections) and d.model == "groundtruth"
        assert (d.header.stamp_ns, d.header.seq, d.header.frame_id) == (f.header.stamp_ns, f.header.seq, f.header.frame_id)
    gt = node.ground_truth()
    assert {o.name for o in dets[-1].objects} == set(gt["objects"])
    o = dets[-1].objects[0]
    assert np.allclose(o.centroid, gt["objects"][o.name][:3]) and not o.stale
    assert not any(k == keys.groundtruth_hands("robot-1", "front") for k, _ in sent)  # no hand on a robot rig

    sent.clear()
    demo = SimService(node, SimServiceConfig(rig="demo", perception="groundtruth"), lambda k, m: sent.append((k, m)))
    demo.reset(ResetRequest(task="push-straight", seed=0))
    hands = [m for k, m in sent if k == keys.groundtruth_hands("demo", "front")]
    assert len(hands) == 1 and isinstance(hands[0], HandKeypoints) and hands[0].backend == "groundtruth"
    assert hands[0].point("thumb_tip") is not None and np.allclose(hands[0].point("wrist"), node.ground_truth()["hand"]["wrist"])
    # without the flag, no oracle streams at all
    sent.clear()
    SimService(node, SimServiceConfig(rig="robot"), lambda k, m: sent.append((k, m))).reset(ResetRequest(task="push-straight", seed=0))
    assert not any("/groundtruth/objects/" in k for k, _ in sent)


@pytest.mark.unit
def test_groundtruth_perception_config_is_checked():
    with pytest.raises(ValueError, match="perception 'oracle'"):
        SimServiceConfig(perception="oracle")
    with pytest.raises(ValueError, match="publish_frames must be on"):
        SimServiceConfig(perception="groundtruth", publish_frames=False)


@pytest.mark.unit
def test_a_stale_or_unstamped_action_is_not_applied_and_is_counted(node):
    from common.messages import Header

    svc = SimService(node, SimServiceConfig(rig="robot", publish_frames=False), lambda k, m: None)
    svc.reset(ResetRequest(task="push-straight", seed=1))
    u = np.array([0.01, 0.0, 0.0, 0.0])
    svc.on_action(Action(header=Header(stamp_ns=0), u=u))  # unstamped (a raw client's)
    svc.on_action(Action(header=Header(stamp_ns=time.time_ns() - 5 * 10**9), u=u))  # 5 s old
    assert node.t == 0 and svc.stale_actions == 2
    svc.on_action(Action(header=Header.now(), u=u))
    assert node.t == 1 and svc.stale_actions == 2
    unchecked = SimService(node, SimServiceConfig(rig="robot", publish_frames=False, action_max_age_s=0), lambda k, m: None)
    unchecked.on_action(Action(header=Header(stamp_ns=0), u=u))
    assert node.t == 2


@pytest.mark.unit
def test_the_frame_history_is_sized_in_mb_to_outlast_a_recorders_pause():
    from common.messages import CameraCalibration, Header, RawImage, RGBDFrame
    from services.sim.config import SimServiceConfig
    from services.sim.service import MIN_FRAME_HISTORY, frame_history

    def of(w, h):
        return RGBDFrame(header=Header(1, "front", 0), color=RawImage.of(np.zeros((h, w, 3), np.uint8), "rgb8"),
                         depth=RawImage.of(np.zeros((h, w), np.uint16), "16UC1"),
                         calibration=CameraCalibration.pinhole(np.eye(3), w, h, np.eye(4)))

    mb = SimServiceConfig().frame_history_mb
    assert frame_history(of(320, 240), mb) == 125  # 384 KB a frame: ~20 s of a robot rig at 6 frames/s
    assert frame_history(of(640, 480), mb) == 31
    assert frame_history(of(640, 480), 0) == MIN_FRAME_HISTORY
    with pytest.raises(ValueError, match="frame_history_mb -1"):
        SimServiceConfig(frame_history_mb=-1)
