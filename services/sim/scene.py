"""Build a task's world into a pybullet client: table, objects, clutter, robot or hand.

All randomness comes from ``numpy.random.default_rng(seed)``, drawn in a fixed order,
so the same (task, seed, variation, rig) builds the same world bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from services.sim.quiet import import_pybullet

from services.sim import objects as obj
from services.sim import tasks as tk
from services.sim.config import SceneConfig
from services.sim.hand import HandDemonstrator
from services.sim.robot import FINGER_JOINTS, FINGER_MAX, HAND_LINK, PandaArm, orientation

p = import_pybullet()

CAN_GRIP_HEIGHT = 0.075  # robot pour: the gripper holds the can this high (m)


@dataclass
class Scene:
    """Body ids and start configuration of one episode's world."""

    task: str
    rig: str
    names: dict[str, int]  # object name -> body id
    roles: dict[str, str]  # role (block, ring, can, mug) -> object name
    start_xy: dict[str, np.ndarray]  # role -> perturbed start xy
    ee_start: np.ndarray  # perturbed robot end-effector start
    start_yaw: dict[str, float] = field(default_factory=dict)  # role -> start yaw
    spheres: list[int] = field(default_factory=list)
    distractors: list[int] = field(default_factory=list)
    robot: PandaArm | None = None
    hand: HandDemonstrator | None = None
    held_cid: int | None = None  # robot pour: can fixed to the hand
    ee_angle: float = 0.0  # robot end effector's start yaw ("down") or tilt ("side")

    def body(self, role: str) -> int:
        return self.names[self.roles[role]]


def sample_ball(rng: np.random.Generator, dim: int, radius: float) -> np.ndarray:
    """Uniform sample in a ``dim``-ball of ``radius``."""
    v = rng.normal(size=dim)
    v /= max(np.linalg.norm(v), 1e-12)
    return v * radius * rng.uniform() ** (1.0 / dim)


def _seg_dist(pts: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((pts - a) @ ab) / max(ab @ ab, 1e-12), 0.0, 1.0)
    return np.linalg.norm(pts - (a + t[:, None] * ab), axis=1)


def clutter_positions(rng: np.random.Generator, n: int, keep_out: list[np.ndarray], paths: list[list[np.ndarray]],
                      ) -> list[np.ndarray]:
    """Up to ``n`` distractor positions clear of the task objects, their paths and each other."""
    out: list[np.ndarray] = []
    for _ in range(200 * max(n, 1)):
        if len(out) >= n:
            break
        c = np.array([rng.uniform(-0.27, 0.3), rng.uniform(-0.3, 0.3)])
        if any(np.linalg.norm(c - k) < 0.12 for k in keep_out) or any(np.linalg.norm(c - o) < 0.07 for o in out):
            continue
        if any(_seg_dist(c[None], a, b)[0] < 0.1 for path in paths for a, b in zip(path[:-1], path[1:])):
            continue
        if np.linalg.norm(c - np.array([-0.3, 0.0])) < 0.12:  # keep the robot's approach free
            continue
        out.append(c)
    return out


def build(bc, task: str, seed: int, cfg: SceneConfig, rig: str) -> Scene:
    """Create the world of ``task`` (after ``bc.resetSimulation()``)."""
    layout = tk.LAYOUTS[task]
    rng = np.random.default_rng(seed)
    r = cfg.perturbation_diameter / 2
    start = {role: np.asarray(xy) + sample_ball(rng, 2, r) for role, xy in sorted(layout.objects.items())}
    ee = np.asarray(layout.ee) + sample_ball(rng, 3, r)
    yaws = {role: float(rng.uniform(-cfg.yaw_jitter, cfg.yaw_jitter)) for role in sorted(layout.objects)}
    if layout.held == "block":  # stack-simple: the block starts in the gripper
        start["block"] = ee[:2].copy()
    if layout.held == "can":  # pour: the gripper starts on the can
        ee = np.array([start["can"][0], start["can"][1], CAN_GRIP_HEIGHT])

    table_color = cfg.demo_table_color if (rig == "demo" and cfg.demo_table_color) else cfg.table_color
    obj.make_table(bc, table_color, cfg.background_color)

    names: dict[str, int] = {}
    roles: dict[str, str] = {}
    spheres: list[int] = []
    block_geo = tk.block_geometry(cfg.block)
    for role in sorted(layout.objects):
        xy = start[role]
        z = 0.0
        if role == "block" and layout.held == "block":
            z = ee[2] - block_geo.height / 2 if rig == "robot" else 0.05
        pos = [xy[0], xy[1], z]
        if role == "block":
            name = "yellow_octagon" if cfg.block == "octagon" else "orange_square"
            make = obj.make_octagon if cfg.block == "octagon" else obj.make_square
            names[name] = make(bc, pos, yaws[role], textured=cfg.textures)
        elif role == "ring":
            name = "purple_ring"
            names[name] = obj.make_ring(bc, pos, yaws[role], textured=cfg.textures)
        elif role == "can":
            name = cfg.can
            names[name] = obj.make_can(bc, pos, cfg.can, textured=cfg.textures)
            geo = obj.CAN_GEOMETRY[cfg.can]
            spheres = obj.make_spheres(bc, obj.sphere_stack(cfg.n_spheres, xy, geo.radius - obj.WALL, 0.006))
            for k, s in enumerate(spheres):
                names[f"sphere_{k:02d}"] = s
        elif role == "mug":
            name = "mug"
            names[name] = obj.make_mug(bc, pos, yaws[role], textured=cfg.textures)
        else:  # pragma: no cover - layouts only use the roles above
            raise ValueError(f"unknown role {role!r}")
        roles[role] = name

    paths = []
    if "block" in start and "ring" in start and tk.is_push(task):
        paths.append(tk.push_path(task, start["block"], start["ring"]))
    if "block" in start and "ring" in start:
        paths.append([start["block"], start["ring"]])
    if "can" in start:
        paths.append([start["can"], start["mug"]])
    distractors = []
    for k, c in enumerate(clutter_positions(rng, cfg.clutter, list(start.values()), paths)):
        d = obj.make_distractor(bc, rng, c)
        names[f"distractor_{k}"] = d
        distractors.append(d)

    scene = Scene(task, rig, names, roles, start, ee, yaws, spheres, distractors)
    if rig == "robot":
        _add_robot(bc, scene, layout, block_geo, cfg)
    else:
        from services.sim.demos import hand_script  # local import: demos depends on scene

        first = hand_script(scene, cfg)[0]
        scene.hand = HandDemonstrator(bc, first.pos, first.yaw, first.tilt, first.aperture)
        if layout.held is not None:
            scene.hand.grasp(roles[layout.held], scene.body(layout.held))
    return scene


def _add_robot(bc, scene: Scene, layout: tk.Layout, block_geo: obj.Geometry, scene_cfg: SceneConfig) -> None:
    robot = PandaArm(bc)
    scene.ee_angle = layout.ee_angle
    if scene_cfg.robot_yaw is not None:
        if layout.ee_mode != "down":
            raise ValueError(f"robot_yaw: task {scene.task}'s hand is not pointing down (use None)")
        scene.ee_angle = float(scene_cfg.robot_yaw)
    quat = orientation(layout.ee_mode, scene.ee_angle)
    finger = FINGER_MAX if layout.gripper_open else 0.0
    if scene_cfg.robot_gripper != "task":
        if layout.held is not None:
            raise ValueError(f"robot_gripper={scene_cfg.robot_gripper!r}: task {scene.task} starts with the "
                             f"{layout.held} in the gripper (use 'task')")
        finger = FINGER_MAX if scene_cfg.robot_gripper == "open" else 0.0
    if layout.held == "block":
        finger = block_geo.half_width + 0.0005
    elif layout.held == "can":
        finger = obj.CAN_GEOMETRY[scene.roles["can"]].half_width + 0.001
    robot.teleport(scene.ee_start, quat, finger)
    scene.robot = robot
    if layout.held == "block":
        robot.set_gripper(0.0)  # squeeze: a friction grasp, settled during reset
    elif layout.held == "can":
        # The pour task starts with the can in hand: fix it rigidly to the hand link.
        can = scene.body("can")
        for j in FINGER_JOINTS:
            bc.setCollisionFilterPair(robot.body, can, j, -1, 0)
        ls = bc.getLinkState(robot.body, HAND_LINK, computeForwardKinematics=True)
        hp, hq = ls[0], ls[1]
        op, oq = bc.getBasePositionAndOrientation(can)
        ip, iq = bc.invertTransform(hp, hq)
        rp, rq = bc.multiplyTransforms(ip, iq, op, oq)
        scene.held_cid = bc.createConstraint(robot.body, HAND_LINK, can, -1, p.JOINT_FIXED, [0, 0, 0], rp, [0, 0, 0],
                                             rq, [0, 0, 0, 1])
        bc.changeConstraint(scene.held_cid, maxForce=200.0)
        robot.set_gripper(finger, force=5.0)
