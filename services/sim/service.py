"""The sim service's procedures and streams, free of Zenoh: :class:`SimService` wraps a
:class:`~services.sim.node.SimNode` and speaks messages.

Procedures (``veg/<rig>/@rpc/sim/<name>``, declared in :data:`common.procedures.SIM`):
``reset``, ``step`` (robot rig), ``demo_step`` (demo rig), ``render`` and ``status``; each is a
method of :class:`SimService` of the same name. After every reset and step the service publishes,
before it replies, so a caller holding the reply knows the frames are out:

* ``veg/<rig>/sim/robot/state``: RobotState (robot rig);
* ``veg/<rig>/camera/<camera>/rgbd``: RGBDFrame with calibration, one per published camera;
* ``veg/<rig>/sim/groundtruth/scene``: GroundTruth (object poses, hand keypoints) - for
  evaluation and named oracle ablations only, never for perception;
* with ``perception="groundtruth"`` (a NAMED ORACLE): the graph's node messages from ground truth,
  each with its camera frame's header (stamp, seq, frame_id), published right after the frame:
  ``veg/<rig>/sim/groundtruth/objects/<camera>/detections`` (ObjectDetections, every object) and,
  on the demo rig, ``veg/<rig>/sim/groundtruth/hands/<camera>/keypoints`` (HandKeypoints);
* ``veg/<rig>/sim/episode``: Episode events (reset, end with success); the reset names
  ``step_s`` and ``fps``.

``status`` also says how many messages this process has published on each key
(``EpisodeStatus.published``): ``veg demo record`` checks its recording against it.

Frames are numbered (``header.seq``) here, per camera, and published with that header, so the
ground-truth node messages can carry the same one. Stamps are simulated time: the reset's wall-clock time plus the episode's simulated time,
so the frames after step k are stamped ``reset + k * 0.4 s`` (step-aligned) and, with
``fps`` > 0 (demo rig), the frames rendered inside a step carry the sub-step's own time.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import numpy as np

from common import keys, pinhole
from common.messages import (
    Action,
    Empty,
    Episode,
    EpisodeStatus,
    GroundTruth,
    HandKeypoints,
    HandState,
    Header,
    Message,
    ObjectDetection,
    ObjectDetections,
    RenderRequest,
    ResetRequest,
    RGBDFrame,
    RobotState,
    StepRequest,
)
from common.frames import frame_from_arrays
from common.procedures import EpisodeOver, NoEpisode  # noqa: F401 - re-exported: the errors SIM declares
from common.workers import LogThrottle
from services.sim.camera import Frame
from services.sim.config import SceneConfig, SimServiceConfig  # noqa: F401 - SimServiceConfig re-exported
from services.sim.node import SimNode

DEPTH_SCALE = 0.001  # published depth: uint16 millimetres, like a RealSense
MIN_FRAME_HISTORY = 8  # frames kept per camera for recovery at least (8 x 0.4 MB at 320x240, 8 x 1.5 MB at 640x480)


def frame_history(frame: RGBDFrame, mb: float) -> int:
    """Frames of ``frame``'s size that fit in ``mb`` MB (``SimServiceConfig.frame_history_mb``), at least MIN_FRAME_HISTORY."""
    size = frame.color.data.nbytes + frame.depth.data.nbytes
    return max(MIN_FRAME_HISTORY, int(mb * 1e6 // max(size, 1)))


def frame_message(frame: Frame, stamp_ns: int) -> RGBDFrame:
    """A render as the RGBDFrame ``veg sim`` publishes: depth in uint16 millimetres, K and the table-frame pose."""
    return frame_from_arrays(frame.rgb, frame.depth, frame.K, depth_scale=DEPTH_SCALE, camera=frame.camera, pose=frame.T_table_camera, stamp_ns=stamp_ns)


def robot_message(state, stamp_ns: int) -> RobotState:
    return RobotState(header=Header(stamp_ns, "table", 0), t=state.t, joint_positions=np.asarray(state.joint_positions, np.float64),
                      ee_position=np.asarray(state.ee_position, np.float64), ee_quaternion=np.asarray(state.ee_quaternion, np.float64),
                      ee_yaw=float(state.ee_yaw), ee_tilt=float(state.ee_tilt), gripper=float(state.gripper), clamped=bool(state.clamped),
                      applied=np.asarray(state.applied, np.float64), clamps=list(state.clamps))


def hand_message(state, stamp_ns: int) -> HandState:
    names = list(state.keypoints)
    pts = np.array([state.keypoints[n] for n in names], np.float64).reshape(-1, 3)
    return HandState(header=Header(stamp_ns, "table", 0), t=state.t, keypoint_names=names, keypoints=pts,
                     aperture=float(state.aperture), grasping=state.grasping or "")


def ground_truth_message(gt: dict, stamp_ns: int) -> GroundTruth:
    """``SimNode.ground_truth()`` as the GroundTruth message: object poses, the hand's keypoints or the robot's grasp target and fingertips."""
    names = sorted(gt["objects"])
    poses = np.array([gt["objects"][n] for n in names], np.float64).reshape(-1, 7)
    kp = dict(gt.get("hand") or {})
    if "ee" in gt:  # robot: the grasp target and the two fingertips
        kp = {"ee": np.asarray(gt["ee"][:3]), **gt.get("fingertips", {})}
    kp_names = list(kp)
    kp_pts = np.array([kp[n] for n in kp_names], np.float64).reshape(-1, 3)
    held = gt.get("grasping") or ""
    return GroundTruth(header=Header(stamp_ns, "table", 0), object_names=names, object_poses=poses, keypoint_names=kp_names, keypoints=kp_pts,
                       aperture=float(gt.get("aperture", 0.0)), grasped=bool(held), grasping=held)


def groundtruth_objects_message(gt: dict, frame: RGBDFrame, camera: str) -> ObjectDetections:
    """NAMED ORACLE: every simulated object as an object node (centroid = its base position, score 1,
    never stale, no mask), with ``frame``'s header."""
    objs = [ObjectDetection(name=n, score=1.0, centroid=np.asarray(gt["objects"][n][:3], np.float64), box=np.zeros(4))
            for n in sorted(gt["objects"])]
    return ObjectDetections(header=Header(frame.header.stamp_ns, frame.header.frame_id, frame.header.seq), camera=camera,
                            model="groundtruth", objects=objs)


def groundtruth_hands_message(gt: dict, frame: RGBDFrame, camera: str) -> HandKeypoints:
    """NAMED ORACLE: the simulated hand's keypoints (table frame; ``uv`` projected into ``frame``), with its header."""
    hand = dict(gt.get("hand") or {})
    names = list(hand)
    xyz = np.array([hand[n] for n in names], np.float64).reshape(-1, 3)
    uv, _ = pinhole.project(xyz, frame.calibration.K, frame.calibration.pose)
    return HandKeypoints(header=Header(frame.header.stamp_ns, frame.header.frame_id, frame.header.seq), camera=camera,
                         backend="groundtruth", detected=bool(names), keypoint_names=names, uv=uv.reshape(-1, 2),
                         confidence=np.ones(len(names)), xyz=xyz, stale=np.zeros(len(names), np.uint8),
                         aperture=float(gt.get("aperture", float("nan"))), grasp="closed" if gt.get("grasping") else "open")


class SimService:
    """Procedures over one SimNode; ``publish(key, message)`` sends a stream message."""

    def __init__(self, node: SimNode, config: SimServiceConfig, publish: Callable[[str, Message], None]):
        self.node, self.config, self._publish = node, config, publish
        self.published: dict[str, int] = {}  # per key: messages handed to the bus by this process (EpisodeStatus.published)
        self._lock = threading.Lock()  # procedures and the action stream share one world
        self.episodes = 0
        self.stale_actions = 0  # action-stream messages too old to apply
        self._throttle = LogThrottle(logging.getLogger("veg.sim"))
        self._t0_ns = 0  # wall time of the episode's reset: stamps are t0 + simulated time
        self._frame_seq: dict[str, int] = {}  # per camera: the next frame's header.seq

    def publish(self, key: str, msg: Message) -> None:
        self.published[key] = self.published.get(key, 0) + 1
        self._publish(key, msg)

    def _stamp(self, sim_s: float) -> int:
        return self._t0_ns + round(sim_s * 1e9)

    # -- procedures ------------------------------------------------------------

    def reset(self, req: ResetRequest) -> Message:
        variation = SceneConfig.from_dict(req.variation)
        with self._lock:
            state = self.node.reset(req.task, req.seed, variation, rig=self.config.scene_rig)
            self.episodes += 1
            self._t0_ns = now = time.time_ns()
            self.publish(keys.sim_episode(self.config.rig), Episode(header=Header(now, "table", 0), event="reset", task=req.task, seed=req.seed, variation=dict(req.variation),
                                                                    step_s=self.node.dt, fps=self.config.fps))
            return self._after(state, now)

    def step(self, req: StepRequest | Action) -> RobotState:
        if self.config.scene_rig != "robot":
            raise ValueError("step is for robot rigs; the demo rig advances with demo_step")
        with self._lock:
            self._check_steppable()
            state = self.node.step(req.u)
            return self._after(state, self._stamp(state.t * self.node.dt))  # type: ignore[return-value]

    def demo_step(self, _req: Empty) -> HandState:
        if self.config.scene_rig != "demo":
            raise ValueError("demo_step is for the demo rig; robot rigs advance with step")
        with self._lock:
            self._check_steppable()
            state = self.node.demo_step(self.config.fps, self._frames_within_step if self.config.publish_frames else None)
            return self._after(state, self._stamp(state.t * self.node.dt))  # type: ignore[return-value]

    def render(self, req: RenderRequest) -> RGBDFrame:
        with self._lock:
            if self.node.scene is None:
                raise NoEpisode("no episode yet: reset first")
            self._check_camera(req.camera)
            return frame_message(self.node.render(req.camera), self._stamp(self.node.t * self.node.dt))

    def status(self, _req: Empty) -> EpisodeStatus:
        with self._lock:
            node = self.node
            if node.scene is None:
                return EpisodeStatus(header=Header.now("table"), rig=self.config.rig, published=dict(self.published))
            verdict = node.verdict()
            return EpisodeStatus(header=Header.now("table"), task=node.scene.task, rig=self.config.rig, t=node.t,
                                 episode_length=node.episode_length, done=node.done, success=verdict.success, cameras=node.cameras(),
                                 published=dict(self.published), failed=list(verdict.failed))

    def on_action(self, msg: Action) -> None:
        """The action stream: applied like a step call, unless it is stale (stamped longer ago than
        ``action_max_age_s``, or not stamped): then the robot holds still and it is counted."""
        limit = self.config.action_max_age_s
        if limit > 0:
            age_s = (time.time_ns() - msg.header.stamp_ns) / 1e9
            if msg.header.stamp_ns <= 0 or age_s > limit:
                self.stale_actions += 1
                self._throttle("stale", logging.WARNING, "action not applied: %s (%d so far)",
                               "not stamped" if msg.header.stamp_ns <= 0 else f"stamped {age_s:.1f} s ago, over {limit:g} s", self.stale_actions)
                return
        self.step(msg)

    # -- streams -----------------------------------------------------------------

    def _check_steppable(self) -> None:
        if self.node.scene is None:
            raise NoEpisode("no episode yet: reset first")
        if self.node.done:
            raise EpisodeOver(f"the episode is over after {self.node.episode_length} steps: reset first")

    def _check_camera(self, camera: str) -> None:
        if camera not in self.node.cameras():
            raise ValueError(f"unknown camera {camera!r}; this rig has {', '.join(self.node.cameras())}")

    def _frames_within_step(self, sim_s: float) -> None:
        """Called by the node at camera times inside a step (``fps``): frames only."""
        for camera in self.config.cameras:
            self._publish_frame(camera, self._stamp(sim_s))

    def _publish_frame(self, camera: str, stamp_ns: int) -> None:
        """One numbered frame of ``camera``; with ground-truth perception its node messages after it."""
        rig = self.config.rig
        frame = frame_message(self.node.render(camera), stamp_ns)
        frame.header.seq = self._frame_seq.get(camera, 0)
        self._frame_seq[camera] = frame.header.seq + 1
        self.publish(keys.camera_rgbd(rig, camera), frame)
        if self.config.perception == "groundtruth":
            gt = self.node.ground_truth()
            self.publish(keys.groundtruth_objects(rig, camera), groundtruth_objects_message(gt, frame, camera))
            if self.config.scene_rig == "demo":
                self.publish(keys.groundtruth_hands(rig, camera), groundtruth_hands_message(gt, frame, camera))

    def _after(self, state, stamp_ns: int) -> Message:
        rig = self.config.rig
        reply: Message = robot_message(state, stamp_ns) if self.config.scene_rig == "robot" else hand_message(state, stamp_ns)
        if isinstance(reply, RobotState):
            self.publish(keys.sim_robot_state(rig), reply)
        if self.config.publish_frames:
            for camera in self.config.cameras:
                self._check_camera(camera)
                self._publish_frame(camera, stamp_ns)
        if self.config.ground_truth:
            self.publish(keys.sim_ground_truth(rig), ground_truth_message(self.node.ground_truth(), stamp_ns))
        if self.node.done:
            self.publish(keys.sim_episode(rig), Episode(header=Header(stamp_ns, "table", 0), event="end", task=self.node.scene.task, success=self.node.success()))
        return reply
