"""``veg collect views``: the wrist camera moved around the static workspace, RGB-D + poses to MCAP.

    veg collect views --task push-straight --scenes 2 --views 300 --out views.mcap
    veg collect views --task pour --set can=tall_can --set textures=false --out plain.mcap

For each scene (task, seed ``seed + s``) the robot follows random smooth trajectories: per
trajectory a start and an end viewpoint on a shell around the workspace centre (distance
``min_distance``..``max_distance``, elevation 25-80 degrees, any azimuth the arm reaches, a
random roll), interpolated over ``views_per_trajectory`` frames. At each viewpoint the arm is
put at an IK solution that holds the wrist camera there (``PandaArm.teleport``; the scene is
static: no physics step runs, nothing moves but the arm) and the wrist camera renders. The pose
recorded is the one forward kinematics gives for the reached joint angles (what hand-eye
calibration gives on a real robot), not the asked one, so an IK miss costs coverage, never
correctness. The camera aims at the task layout's centre (where the user put the objects),
jittered by +-8 cm.

The file holds, per scene: an ``Episode`` (event ``reset``: task, seed, variation) on
``veg/robot/sim/episode``, the frames (``RGBDFrame`` with K and pose) on
``veg/robot/camera/wrist/rgbd``, and the scene's simulator ground truth on
``veg/robot/sim/groundtruth/scene`` (evaluation only; ``--no-ground-truth`` leaves it out).
:func:`read_views` reads it back, frames grouped by scene.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common import keys
from common.messages import Episode, GroundTruth, Header, RGBDFrame, decode, encode
from common.tasks import TASKS

RIG = "robot"
CAMERA = "wrist"


@dataclass(frozen=True)
class CollectConfig:
    task: str = "push-straight"
    scenes: int = 1
    views: int = 300  # per scene (300 beat 60 by +0.03 within PCK@10 with the nce loss: README)
    views_per_trajectory: int = 10
    seed: int = 0
    min_distance: float = 0.28  # camera to the aim point (m); the gripper fills the view nearer than 0.2 m
    max_distance: float = 0.5
    min_elevation_deg: float = 25.0
    max_elevation_deg: float = 80.0
    max_roll_deg: float = 60.0
    object_tilt_deg: float = 0.0  # scenes after the first: each object turned about a random horizontal axis by up to this (0: as laid out)

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"task {self.task!r}: expected one of {', '.join(TASKS)}")
        if self.scenes < 1 or self.views < 2 or self.views_per_trajectory < 2:
            raise ValueError("scenes must be >= 1, views and views_per_trajectory >= 2")
        if not 0.1 <= self.min_distance < self.max_distance <= 1.5:
            raise ValueError(f"need 0.1 <= min_distance < max_distance <= 1.5, got {self.min_distance}, {self.max_distance}")
        if not 0 < self.min_elevation_deg < self.max_elevation_deg <= 89:
            raise ValueError("need 0 < min_elevation_deg < max_elevation_deg <= 89")
        if not 0 <= self.object_tilt_deg <= 180:
            raise ValueError(f"object_tilt_deg {self.object_tilt_deg}: must be in [0, 180]")


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def viewpoint(rng: np.random.Generator, cfg: CollectConfig) -> np.ndarray:
    """(distance, elevation rad, azimuth rad, roll rad) of a random viewpoint."""
    return np.array([rng.uniform(cfg.min_distance, cfg.max_distance),
                     math.radians(rng.uniform(cfg.min_elevation_deg, cfg.max_elevation_deg)),
                     rng.uniform(-math.pi, math.pi), math.radians(rng.uniform(-cfg.max_roll_deg, cfg.max_roll_deg))])


def camera_pose(vp: np.ndarray, aim: np.ndarray) -> np.ndarray:
    """T_table_camera (OpenCV axes) of viewpoint ``vp`` around ``aim``."""
    from services.sim.api import look_at

    r, el, az, roll = vp
    eye = aim + r * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    T = look_at(eye, aim)
    T[:3, :3] = T[:3, :3] @ _rot_z(roll)
    return T


def _pose(pos_quat: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """4x4 of a link's (position, quaternion) as ``PandaArm.hand_pose`` / ``ee_pose`` give it."""
    import pybullet as p

    pos, quat = pos_quat
    T = np.eye(4)
    T[:3, :3] = np.asarray(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
    T[:3, 3] = pos
    return T


def move_wrist_camera(node, T_table_camera: np.ndarray) -> None:
    """Put the arm so that the wrist camera is (as near as IK reaches) at ``T_table_camera``."""
    from scipy.spatial.transform import Rotation

    from services.sim.api import wrist_camera_in_hand

    robot = node.scene.robot
    T_hand_ee = np.linalg.inv(_pose(robot.hand_pose())) @ _pose(robot.ee_pose())
    T_ee = T_table_camera @ np.linalg.inv(wrist_camera_in_hand()) @ T_hand_ee
    quat = Rotation.from_matrix(T_ee[:3, :3]).as_quat()
    robot.teleport(T_ee[:3, 3], quat, robot.finger_target)


def aim_point(task: str) -> np.ndarray:
    from services.sim.api import layout_positions

    xy = np.mean(list(layout_positions(task).values()), axis=0)
    return np.array([xy[0], xy[1], 0.02])


def tilt_objects(node, max_deg: float, rng: np.random.Generator) -> None:
    """Turn each object of the scene about a random horizontal axis through its centre by up to
    ``max_deg`` (the spheres a can holds turn with it), lifted so it stays above the table: the
    network then sees a can as it looks tipped, which the laid-out scene never shows. No physics
    runs during collection, so the scene stays as put."""
    from scipy.spatial.transform import Rotation

    bc, names = node.bc, dict(node.scene.names)
    solids = {n: b for n, b in names.items() if not n.startswith("sphere_")}
    for name, body in solids.items():
        pos, quat = (np.asarray(v, float) for v in bc.getBasePositionAndOrientation(body))
        axis = _rot_z(rng.uniform(0, 2 * math.pi)) @ np.array([1.0, 0.0, 0.0])
        R = Rotation.from_rotvec(axis * math.radians(rng.uniform(0, max_deg)))
        lo, hi = bc.getAABB(body)
        lift = np.array([0.0, 0.0, 0.5 * float(np.linalg.norm(np.subtract(hi, lo)))])  # above the table whatever the turn
        centre = pos + lift
        bc.resetBasePositionAndOrientation(body, centre.tolist(), (R * Rotation.from_quat(quat)).as_quat().tolist())
        if name == "can":
            for sphere in (b for n, b in names.items() if n.startswith("sphere_")):
                sp, sq = (np.asarray(v, float) for v in bc.getBasePositionAndOrientation(sphere))
                bc.resetBasePositionAndOrientation(sphere, (centre + R.apply(sp - pos)).tolist(), sq.tolist())


def collect(cfg: CollectConfig, variation: dict, out: str | Path, ground_truth: bool = True, progress=None) -> dict:
    """Write the views of ``cfg.scenes`` scenes to ``out``; returns counts."""
    from common.recording.sink import McapSink
    from services.sim.api import SimNode, frame_message, ground_truth_message

    rng = np.random.default_rng(cfg.seed)
    sink = McapSink(out, metadata={"veg.collect.views": {"config": json.dumps(cfg.__dict__), "variation": json.dumps(variation),
                                                           "ground_truth_key": keys.sim_ground_truth(RIG) if ground_truth else ""}},
                    overwrite=True)
    seq, miss = 0, []
    t_start = time.perf_counter()
    with SimNode() as node, sink:
        for s in range(cfg.scenes):
            seed = cfg.seed + s
            node.reset(cfg.task, seed, variation, rig=RIG)
            if cfg.object_tilt_deg > 0 and s > 0:
                tilt_objects(node, cfg.object_tilt_deg, rng)
            now = time.time_ns()
            ep = Episode(header=Header(now, "table", s), event="reset", task=cfg.task, seed=seed, variation=dict(variation))
            sink.write(keys.sim_episode(RIG), encode(ep), Episode.encoding(), now)
            if ground_truth:
                gt = ground_truth_message(node.ground_truth(), now)
                sink.write(keys.sim_ground_truth(RIG), encode(gt), GroundTruth.encoding(), now)
            aim0 = aim_point(cfg.task)
            n = 0
            while n < cfg.views:
                a, b = viewpoint(rng, cfg), viewpoint(rng, cfg)
                b[2] = a[2] + np.clip(b[2] - a[2], -1.2, 1.2)  # sweep at most ~70 degrees of azimuth
                aim = aim0 + np.r_[rng.uniform(-0.08, 0.08, 2), 0.0]
                for w in np.linspace(0, 1, cfg.views_per_trajectory):
                    if n >= cfg.views:
                        break
                    T = camera_pose((1 - w) * a + w * b, aim)
                    move_wrist_camera(node, T)
                    frame = node.render(CAMERA)
                    miss.append(float(np.linalg.norm(frame.T_table_camera[:3, 3] - T[:3, 3])))
                    now = time.time_ns()
                    msg = frame_message(frame, now)
                    msg.header.seq = seq
                    sink.write(keys.camera_rgbd(RIG, CAMERA), encode(msg), RGBDFrame.encoding(), now)
                    seq += 1
                    n += 1
                    if progress:
                        progress(seq)
    return {"frames": seq, "scenes": cfg.scenes, "seconds": time.perf_counter() - t_start,
            "ik_miss_median_m": float(np.median(miss)) if miss else 0.0}


@dataclass
class Scene:
    """The frames of one scene of a views file."""

    task: str
    seed: int
    variation: dict
    frames: list[RGBDFrame]
    ground_truth: GroundTruth | None = None


def read_views(path: str | Path) -> list[Scene]:
    """The scenes of a views file (``veg collect views``), frames in order."""
    from common.recording.reader import read

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such views file")
    scenes: list[Scene] = []
    frame_key, ep_key, gt_key = keys.camera_rgbd(RIG, CAMERA), keys.sim_episode(RIG), keys.sim_ground_truth(RIG)
    for r in read(path):
        if r.key == ep_key:
            ep = decode(r.payload, Episode, key=r.key)
            scenes.append(Scene(ep.task, ep.seed, dict(ep.variation), []))
        elif r.key == gt_key and scenes:
            scenes[-1].ground_truth = decode(r.payload, GroundTruth, key=r.key)
        elif r.key == frame_key:
            if not scenes:
                scenes.append(Scene("", 0, {}, []))
            scenes[-1].frames.append(decode(r.payload, RGBDFrame, key=r.key))
    if not any(s.frames for s in scenes):
        raise ValueError(f"{path}: no wrist frames on {frame_key} (not a views file?)")
    return [s for s in scenes if s.frames]


def main(argv: list[str] | None = None) -> int:
    """``veg collect views ...``"""
    from tqdm import tqdm

    from services.sim.api import SceneConfig, parse_overrides

    parser = argparse.ArgumentParser(prog="veg collect", description="Collect training data for the perception services.")
    sub = parser.add_subparsers(dest="what", required=True)
    v = sub.add_parser("views", help="wrist-camera views of the static workspace (RGB-D + poses) to MCAP",
                       description=__doc__.split("\n\n")[0])
    v.add_argument("--out", required=True, help="MCAP file to write (replaced if it exists)")
    v.add_argument("--task", default="push-straight", choices=list(TASKS))
    v.add_argument("--scenes", type=int, default=1, help="scenes (seeds seed, seed+1, ...)")
    v.add_argument("--views", type=int, default=CollectConfig.views, help="frames per scene")
    v.add_argument("--views-per-trajectory", type=int, default=10)
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--object-tilt", type=float, default=0.0, metavar="DEG",
                   help="scenes after the first: each object turned about a random horizontal axis by up to DEG (views of tipped objects)")
    v.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scene variation, e.g. textures=false, block=square")
    v.add_argument("--no-ground-truth", action="store_true", help="leave simulator ground truth out")
    args = parser.parse_args(argv)
    try:
        cfg = CollectConfig(task=args.task, scenes=args.scenes, views=args.views, views_per_trajectory=args.views_per_trajectory, seed=args.seed,
                            object_tilt_deg=args.object_tilt)
        variation = parse_overrides(args.set)
        SceneConfig.from_dict(variation)
        out = Path(args.out)
        if not out.parent.is_dir():
            raise ValueError(f"{out}: folder {out.parent} does not exist")
    except ValueError as e:
        parser.error(str(e))
    bar = tqdm(total=cfg.views * cfg.scenes, desc="views", file=sys.stderr)
    got = collect(cfg, variation, out, ground_truth=not args.no_ground_truth, progress=lambda n: bar.update(1))
    bar.close()
    print(f"{out}: {got['frames']} frames of {got['scenes']} scene(s) in {got['seconds']:.1f} s; "
          f"median distance of the reached camera from the asked one {got['ik_miss_median_m'] * 100:.1f} cm")
    return 0
