"""The logic behind the sim service: one simulated workspace, reset and stepped by RPC.

Usage::

    node = SimNode(SimConfig())
    state = node.reset("push-straight", seed=3)                # robot rig
    state = node.step(np.array([0.01, 0.0, 0.0, 0.0]))         # 0.4 s of simulated time
    frame = node.render("front")
    node.reset("push-straight", seed=3, rig="demo")             # the human demonstration
    for hand in run_demonstration(node, "push-straight", 3): ...

Actions are 4-D: end-effector Δxyz (m) plus the task's 4th dimension (Δyaw for
pushing, gripper command in [0 closed, 1 open] for stacking, Δtilt for pouring); see
:class:`common.tasks.ActionSpace`. The node clamps every action to the task's limits
and the workspace bounds and never trusts the sender.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from services.sim.quiet import import_pybullet


from common.tasks import ActionSpace, TaskSettings
from services.sim import camera as cam
from services.sim import checks as ck
from services.sim import demos
from services.sim import objects as obj
from services.sim import tasks as tk
from services.sim.config import RIGS, SceneConfig, SimConfig
from services.sim.hand import HandSnapshot
from services.sim.quiet import c_output_to_devnull
from services.sim.robot import FINGER_MAX, HAND_LINK, orientation, tilt_of, yaw_of
from services.sim.scene import Scene, build

p = import_pybullet()
with c_output_to_devnull():  # pybullet_utils imports pybullet too
    from pybullet_utils import bullet_client

HOLD_MIN_OPENING = 0.01  # m: fingers further apart than this, both touching a body, hold it between them

STEP_S = TaskSettings.dt  # the control step before any task is set (each task's settings say its own)
GRAVITY = -9.81
SETTLE_SUBSTEPS = 48  # physics sub-steps at reset before t = 0 (objects and grasps settle)
WORKSPACE_LO = np.array([-0.3, -0.35, 0.008])
WORKSPACE_HI = np.array([0.32, 0.35, 0.40])
MAX_LAG = 0.05  # commanded end-effector target stays within this of the actual one (m)
WRIST_EYE = np.array([0.1, 0.0, -0.03])  # wrist camera in the panda_hand frame (z: approach)
WRIST_LOOK = np.array([0.0, 0.0, 0.25])  # ... looking at this point ahead of the fingers
WRIST_POSE = dict(fov_deg=70.0, near=0.02, far=2.0)
# Every limit that may change an action, as reported in RobotState.clamps (common.messages).
CLAMPS = ("translation", "rotation", "gripper", "tilt", "workspace", "lag")


def wrap_angle(a: float) -> float:
    """``a`` in [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class ArmSnapshot:
    """The robot after a reset or a step (table frame); the service sends it as a
    :class:`common.messages.RobotState`."""

    t: int  # step index: 0 after reset, k after k steps
    joint_positions: np.ndarray  # (7,) rad
    ee_position: np.ndarray  # (3,) m, panda_grasptarget
    ee_yaw: float  # rad: heading of the hand's x axis ("down") or approach axis ("side")
    ee_tilt: float  # rad: pour tilt ("side"); 0 for a hand pointing straight down
    ee_quaternion: np.ndarray  # (4,) x, y, z, w
    gripper: float  # distance between the fingers, m (0 closed .. 0.08 open)
    clamped: bool  # the last action was changed by any limit (see ``clamps``)
    applied: np.ndarray = field(default_factory=lambda: np.zeros(4))  # (4,) the action actually applied
    clamps: tuple[str, ...] = ()  # which limits changed it: CLAMPS


class SimNode:
    """One pybullet world (its own DIRECT client), reset per episode."""

    def __init__(self, config: SimConfig | Mapping[str, Any] | None = None) -> None:
        self.config = config if isinstance(config, SimConfig) else SimConfig.from_dict(config)
        with c_output_to_devnull():  # "argv[0]=" on connect
            self.bc = bullet_client.BulletClient(connection_mode=p.GUI if self.config.gui else p.DIRECT)
        self._renderer = p.ER_TINY_RENDERER
        if self.config.renderer == "egl":
            self._load_egl()
        self.scene: Scene | None = None
        self.settings: TaskSettings | None = None
        self.variation = SceneConfig()
        self.t = 0
        self._clamps: tuple[str, ...] = ()
        self._applied = np.zeros(4)
        self.history: ck.History | None = None

    def _load_egl(self) -> None:
        # Must happen before any body exists, or EGL renders an empty scene.
        import pkgutil

        egl = pkgutil.get_loader("eglRenderer")
        plugin = self.bc.loadPlugin(egl.get_filename(), "_eglRendererPlugin") if egl else -1
        if plugin < 0:
            plugin = self.bc.loadPlugin("eglRendererPlugin")
        if plugin < 0:
            raise RuntimeError("renderer='egl' requested but the pybullet EGL plugin could not be loaded")
        self._renderer = p.ER_BULLET_HARDWARE_OPENGL

    # --- episode --------------------------------------------------------------------------------
    def reset(self, task: str, seed: int, variation: SceneConfig | Mapping[str, Any] | None = None,
              rig: str = "robot", script: Callable[[Scene], list[demos.Waypoint]] | None = None,
              ) -> ArmSnapshot | HandSnapshot:
        """Build ``task``'s world for ``seed``; returns the robot's (or, rig="demo", the hand's) state.

        ``script`` (demo rig; tests of the success checks) replaces the task's demonstration:
        it maps the built scene to the hand's waypoints (the first must match the task's).
        """
        settings = tk.settings(task)
        if rig not in RIGS:
            raise ValueError(f"unknown rig {rig!r}; known rigs: {', '.join(RIGS)}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        variation = variation if isinstance(variation, SceneConfig) else SceneConfig.from_dict(variation)
        bc = self.bc
        bc.resetSimulation()
        if self.config.gui:
            bc.configureDebugVisualizer(p.COV_ENABLE_RENDERING, 0)
        bc.setGravity(0, 0, GRAVITY)
        bc.setTimeStep(settings.dt / self.config.substeps)
        bc.setPhysicsEngineParameter(numSolverIterations=self.config.solver_iterations,
                                     deterministicOverlappingPairs=1, enableConeFriction=1)
        self.scene = build(bc, task, int(seed), variation, rig)
        if self.config.gui:
            bc.configureDebugVisualizer(p.COV_ENABLE_RENDERING, 1)
        self.settings, self.variation, self.t = settings, variation, 0
        self._clamps, self._applied = (), np.zeros(4)
        self._goal = self._compute_goal()
        self._new_history()
        if rig == "robot":
            self._layout = tk.LAYOUTS[task]
            self._target = self.scene.ee_start.copy()
            self._angle = self.scene.ee_angle
            self._finger = self.scene.robot.finger_target
            self._physics(self._target, self._angle, self._target, self._angle, SETTLE_SUBSTEPS)
            return self.robot_state()
        waypoints = demos.hand_script(self.scene, variation) if script is None else script(self.scene)
        self._script = demos.trajectory(waypoints, settings.episode_length)
        row = self._script[0]
        self._hand_physics(row, row, SETTLE_SUBSTEPS)
        return self.scene.hand.state(0)

    def _require(self, rig: str | None = None) -> Scene:
        if self.scene is None:
            raise RuntimeError("call reset(task, seed) first")
        if rig is not None and self.scene.rig != rig:
            other = "step(action)" if self.scene.rig == "robot" else "demo_step()"
            raise RuntimeError(f"this episode uses rig={self.scene.rig!r}; use {other}")
        return self.scene

    @property
    def dt(self) -> float:
        """The control step of the episode's task (s): its settings' ``dt``."""
        return self.settings.dt if self.settings is not None else STEP_S

    @property
    def episode_length(self) -> int:
        self._require()
        return self.settings.episode_length

    @property
    def done(self) -> bool:
        return self.scene is not None and self.t >= self.settings.episode_length

    def step(self, action) -> ArmSnapshot:
        """Apply one 4-D action for 0.4 s (clamped; NaN/inf or a wrong shape raise ValueError)."""
        scene = self._require("robot")
        if self.done:
            raise RuntimeError(f"episode is over after {self.settings.episode_length} steps; reset first")
        a = validate_action(action)
        s = self.settings
        clamps: list[str] = []
        d = np.clip(a[:3], -s.max_translation, s.max_translation)
        if np.any(d != a[:3]):
            clamps.append("translation")
        applied = a.copy()
        angle = self._angle
        if s.action_space is ActionSpace.STACK:
            g = float(np.clip(a[3], 0.0, 1.0))
            if g != a[3]:
                clamps.append("gripper")
            if s.gripper_closed:
                g = 0.0
            self._finger = g * FINGER_MAX
            applied[3] = g
        else:
            r = float(np.clip(a[3], -s.max_rotation, s.max_rotation))
            if r != a[3]:
                clamps.append("rotation")
            if s.action_space is ActionSpace.POUR:
                lo, hi = tk.TILT_RANGE
                if not lo <= angle + r <= hi:
                    clamps.append("tilt")
                r = float(np.clip(angle + r, lo, hi)) - angle
                angle = angle + r
            else:
                angle = wrap_angle(angle + r)
            applied[3] = r  # the rotation turned (unwrapped)
        want = self._target + d
        target = np.clip(want, WORKSPACE_LO, WORKSPACE_HI)
        if np.any(target != want):
            clamps.append("workspace")
        actual, _ = scene.robot.ee_pose()
        lag = target - actual
        if np.linalg.norm(lag) > MAX_LAG:  # no wind-up when pushing against something
            target = actual + lag * (MAX_LAG / np.linalg.norm(lag))
            clamps.append("lag")
        applied[:3] = target - self._target
        if s.gripper_closed:
            self._finger = 0.0
        self._physics(self._target, self._angle, target, angle, self.config.substeps)
        self._target, self._angle = target, angle
        self._clamps, self._applied = tuple(clamps), applied
        self.t += 1
        return self.robot_state()

    def _physics(self, p0: np.ndarray, a0: float, p1: np.ndarray, a1: float, n: int) -> None:
        """``n`` sub-steps moving the IK target from (p0, a0) to (p1, a1) over 3/4 of them."""
        robot, cfg = self.scene.robot, self.config
        robot.set_gripper(self._finger)
        ramp = max(1.0, 0.75 * n)
        turn = a1 - a0 if self._layout.ee_mode == "side" else wrap_angle(a1 - a0)  # yaw: the short way round
        for k in range(n):
            if k % cfg.ik_every == 0:
                f = min(1.0, (k + cfg.ik_every) / ramp)
                robot.command_pose(p0 + f * (p1 - p0), orientation(self._layout.ee_mode, a0 + f * turn))
            self.bc.stepSimulation()
            if k % ck.SAMPLE_EVERY == ck.SAMPLE_EVERY - 1:
                self._observe()

    def demo_step(self, fps: float = 0.0, on_frame: Callable[[float], None] | None = None) -> HandSnapshot:
        """Advance the scripted demonstration by one 0.4 s step (rig="demo").

        With ``fps`` > 0, ``on_frame(sim_time_s)`` is called at the sub-steps nearest each
        camera time strictly inside the step (episode time j / fps), so the caller can render
        a video at camera rate; the step-aligned frame (after the step) is the caller's as before.
        """
        scene = self._require("demo")
        if self.done:
            raise RuntimeError(f"demonstration is over after {self.settings.episode_length} steps")
        n = self.config.substeps
        at = frame_substeps(self.t, fps, n, self.dt) if fps > 0 and on_frame is not None else {}
        self._hand_physics(self._script[self.t], self._script[self.t + 1], n,
                           {s: (lambda s=s: on_frame((self.t + s / n) * self.dt)) for s in at})
        self.t += 1
        return scene.hand.state(self.t)

    def _hand_physics(self, r0: np.ndarray, r1: np.ndarray, n: int,
                      after: Mapping[int, Callable[[], None]] | None = None) -> None:
        """``n`` sub-steps towards ``r1``; ``after[s]()`` runs after sub-step s (1..n-1)."""
        hand = self.scene.hand
        graspable = {name: self.scene.names[name] for name in self.scene.roles.values()}
        for k in range(n):
            r = r0 + (k + 1) / n * (r1 - r0)
            hand.command(r[:3], r[3], r[4], r[5])
            self.bc.stepSimulation()
            if k % 4 == 3:
                hand.update_grasp(graspable)
            if k % ck.SAMPLE_EVERY == ck.SAMPLE_EVERY - 1:
                self._observe()
            if after and k + 1 in after:
                after[k + 1]()

    # --- observation ----------------------------------------------------------------------------
    def robot_state(self) -> ArmSnapshot:
        robot = self._require("robot").robot
        pos, quat = robot.ee_pose()
        R = np.asarray(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        if self._layout.ee_mode == "side":
            yaw, tilt = math.atan2(R[1, 2], R[0, 2]), tilt_of(quat)
        else:
            yaw, tilt = yaw_of(quat), math.acos(float(np.clip(-R[2, 2], -1.0, 1.0)))
        return ArmSnapshot(self.t, robot.joint_positions(), pos, float(yaw), float(tilt), quat,
                          robot.finger_opening(), bool(self._clamps), self._applied.copy(), self._clamps)

    def cameras(self) -> list[str]:
        """Names accepted by :meth:`render` in the current episode."""
        scene = self._require()
        return ["front", "side", "wrist"] if scene.rig == "robot" else ["front", "side"]

    def camera_spec(self, camera: str = "front") -> cam.CameraSpec:
        scene = self._require()
        v = self.variation
        if camera == "front":
            return cam.CameraSpec.from_pose("front", v.robot_camera if scene.rig == "robot" else v.demo_camera)
        if camera == "side":
            return cam.CameraSpec.from_pose("side", v.side_camera)
        if camera == "wrist" and scene.rig == "robot":
            s = self.bc.getLinkState(scene.robot.body, HAND_LINK, computeForwardKinematics=True)
            R = np.asarray(p.getMatrixFromQuaternion(s[5])).reshape(3, 3)
            o = np.asarray(s[4])
            T = cam.look_at(o + R @ WRIST_EYE, o + R @ WRIST_LOOK, up=-R[:, 0])
            return cam.CameraSpec("wrist", T_table_camera=T, **WRIST_POSE)
        raise ValueError(f"unknown camera {camera!r}; cameras in this episode: {', '.join(self.cameras())}")

    def render(self, camera: str = "front", segmentation: bool = False) -> cam.Frame:
        """RGB-D frame of ``camera`` with its intrinsics and table-frame extrinsics."""
        spec = self.camera_spec(camera)
        return cam.render(self.bc, spec, self.config.width, self.config.height, self.variation.lighting,
                          self._renderer, segmentation)

    def object_poses(self) -> dict[str, np.ndarray]:
        scene = self._require()
        out = {}
        for name, body in scene.names.items():
            pos, quat = self.bc.getBasePositionAndOrientation(body)
            out[name] = np.array([*pos, *quat])
        return out

    def ground_truth(self) -> dict[str, Any]:
        """Object poses (name -> [x, y, z, qx, qy, qz, qw]), roles, goal, and the robot or hand.

        Robot: ``ee`` pose, ``fingertips`` (name -> xyz), ``aperture`` (= ``gripper``, the finger
        opening) and ``grasping``; hand: ``hand`` keypoints, ``aperture``, ``grasping``.
        """
        scene = self._require()
        gt: dict[str, Any] = {"t": self.t, "task": scene.task, "rig": scene.rig,
                              "objects": self.object_poses(), "roles": dict(scene.roles),
                              "goal": None if self._goal is None else self._goal.copy()}
        if scene.rig == "robot":
            robot = scene.robot
            pos, quat = robot.ee_pose()
            gt["ee"] = np.array([*pos, *quat])
            gt["gripper"] = gt["aperture"] = robot.finger_opening()
            gt["fingertips"] = robot.fingertips()
            gt["grasping"] = self._robot_grasping()
        else:
            hs = scene.hand.state(self.t)
            gt["hand"] = hs.keypoints
            gt["aperture"] = hs.aperture
            gt["grasping"] = hs.grasping
        return gt

    def _robot_grasping(self) -> str | None:
        """The task object the gripper holds: fixed to the hand (pour) or touched by both fingers."""
        scene = self.scene
        if scene.held_cid is not None:
            return scene.roles["can"]
        for name in scene.roles.values():
            if scene.robot.touching(scene.names[name]):
                return name
        return None

    def _new_history(self) -> None:
        scene = self.scene
        path = tk.push_path(scene.task, scene.start_xy["block"], scene.start_xy["ring"]) if tk.is_push(scene.task) else None
        self.history = ck.History(scene.task, path, scene.start_xy.get("ring"), scene.start_xy.get("mug"))

    def _observe(self) -> None:
        """Feed the success checks' history with the current poses and contacts (during the physics)."""
        scene, bc = self.scene, self.bc
        kw: dict[str, Any] = {}
        if "block" in scene.roles:
            block = scene.body("block")
            kw["block_pos"] = np.asarray(bc.getBasePositionAndOrientation(block)[0])
            kw["block_h"] = tk.block_geometry(self.variation.block).height
            kw["block_held"] = self._holds(block)
            kw["contacts"] = np.array([c[6] for c in bc.getContactPoints(self._manipulator(), block)]).reshape(-1, 3)
        if "ring" in scene.roles:
            pos, q = bc.getBasePositionAndOrientation(scene.body("ring"))
            kw["ring_pos"], kw["ring_up"] = np.asarray(pos), _up(q)
        if "can" in scene.roles:
            kw["can_up"] = _up(bc.getBasePositionAndOrientation(scene.body("can"))[1])
        if "mug" in scene.roles:
            pos, q = bc.getBasePositionAndOrientation(scene.body("mug"))
            kw["mug_pos"], kw["mug_up"] = np.asarray(pos), _up(q)
        self.history.observe(**kw)

    def _manipulator(self) -> int:
        """The body that acts on the objects: the robot arm or the demonstrator's hand."""
        return self.scene.robot.body if self.scene.rig == "robot" else self.scene.hand.body

    def _holds(self, body: int) -> bool:
        """Whether the hand's grasp or the gripper holds ``body``: both fingers on it with the body
        between them (fingers closed shut and touching it together push, as a pinch does)."""
        scene = self.scene
        if scene.rig == "robot":
            return scene.robot.touching(body) and scene.robot.finger_opening() > HOLD_MIN_OPENING
        return scene.hand.grasping is not None and scene.names.get(scene.hand.grasping) == body

    def _compute_goal(self) -> np.ndarray | None:
        scene = self.scene
        if tk.is_push(scene.task):
            return tk.push_path(scene.task, scene.start_xy["block"], scene.start_xy["ring"])[-1]
        return None

    def success(self) -> bool:
        """Whether the task's success check passes on the episode so far (:meth:`verdict`)."""
        return self.verdict().success

    def verdict(self) -> ck.Verdict:
        """The task's success check on the current state and the episode's history, with the
        clauses that failed and the figures they read (see :mod:`services.sim.checks`)."""
        scene = self._require()
        bc = self.bc
        if "block" in scene.roles:
            block = scene.body("block")
            pos, q = bc.getBasePositionAndOrientation(block)
            pos, up = np.asarray(pos), _up(q)
            speed = float(np.linalg.norm(bc.getBaseVelocity(block)[0]))
            if tk.is_push(scene.task):
                return ck.push_verdict(scene.task, pos, up, speed, self._holds(block), self._goal, self.history)
            ring = scene.body("ring")
            ring_pos, _ = bc.getBasePositionAndOrientation(ring)
            touched = len(bc.getContactPoints(self._manipulator(), block)) > 0 or self._holds(block)
            on_ring = len(bc.getContactPoints(block, ring)) > 0
            geo = tk.block_geometry(self.variation.block)
            return ck.stack_verdict(pos, up, geo.height, np.asarray(ring_pos), speed, touched, on_ring, self.history)
        can = scene.body("can")
        held = scene.held_cid is not None if scene.rig == "robot" else self._holds(can)
        return ck.pour_verdict(self.spheres_poured(), self.history, can_held=held)

    def _sphere_positions(self) -> np.ndarray:
        return np.array([self.bc.getBasePositionAndOrientation(s)[0] for s in self.scene.spheres])

    def spheres_in_mug(self) -> np.ndarray:
        """Which spheres lie inside the mug's cavity (wherever they came from)."""
        scene = self._require()
        mug_pos, mug_q = self.bc.getBasePositionAndOrientation(scene.body("mug"))
        return ck.spheres_in_container(self._sphere_positions(), np.asarray(mug_pos), np.asarray(mug_q), obj.MUG,
                                       upright_cos=ck.MUG_UPRIGHT_COS)

    def spheres_in_can(self) -> np.ndarray:
        scene = self._require()
        can_pos, can_q = self.bc.getBasePositionAndOrientation(scene.body("can"))
        return ck.spheres_in_container(self._sphere_positions(), np.asarray(can_pos), np.asarray(can_q),
                                       obj.CAN_GEOMETRY[self.variation.can])

    def spheres_poured(self) -> np.ndarray:
        """Spheres that left the can and rest in the mug (what the pour check counts)."""
        scene = self._require()
        speed = np.array([np.linalg.norm(self.bc.getBaseVelocity(s)[0]) for s in scene.spheres])
        return ck.poured(self.spheres_in_mug(), self.spheres_in_can(), speed)

    def close(self) -> None:
        if self.bc is not None:
            self.bc.disconnect()
            self.bc = None
            self.scene = None

    def __enter__(self) -> "SimNode":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def frame_substeps(t: int, fps: float, substeps: int, dt: float = STEP_S) -> list[int]:
    """Sub-steps (1..substeps-1) of step ``t`` nearest the camera times j / fps strictly inside it."""
    lo, hi = t * dt, (t + 1) * dt
    j = np.arange(math.floor(lo * fps) + 1, math.ceil(hi * fps))
    times = j / fps
    times = times[(times > lo + 1e-9) & (times < hi - 1e-9)]
    subs = np.clip(np.rint((times - lo) / dt * substeps).astype(int), 1, substeps - 1)
    return sorted(set(subs.tolist()))


def _up(quat) -> np.ndarray:
    """The body's z axis in the table frame."""
    return np.asarray(p.getMatrixFromQuaternion(quat)).reshape(3, 3)[:, 2]


def validate_action(action) -> np.ndarray:
    """The action as a float (4,) array; ValueError for a wrong shape or non-finite entries."""
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"action must be 4 numbers, got {action!r}") from None
    if a.shape != (4,):
        raise ValueError(f"action must have shape (4,), got shape {a.shape}")
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise ValueError(f"action has non-finite entries at {bad.tolist()}: {a.tolist()}")
    return a


def run_demonstration(node: SimNode, task: str, seed: int,
                      variation: SceneConfig | Mapping[str, Any] | None = None) -> Iterator[HandSnapshot]:
    """Reset ``node`` to the demo rig and yield the hand's state after each of the task's steps.

    The first item is the state at t = 0 (before any step); render between items to
    record the demonstration video.
    """
    yield node.reset(task, seed, variation, rig="demo")
    while not node.done:
        yield node.demo_step()
