"""Training renders of the simulated hand, made by driving ``services.sim`` in-process.

Each scene is a demo-rig world of a random task and seed with a random variation (clutter,
block and can substitution, table and background colours, lighting, a demo camera jittered about
the default or, for a share ``wide_share`` of them, drawn anywhere over the viewpoint range).
In each scene the hand is put into random poses - near the task's own scripted trajectory and
anywhere over the workspace - with a random aperture, and rendered. The simulator's ground truth
gives the labels (pixel keypoints, their 3D points, visibility from the segmentation mask);
it is used for nothing else. At run time the detector sees only pixels.

Whole scripted demonstrations are rendered too (:func:`render_demo`: objects really held, by
physics), and those of the tasks that hold something once more with every frame where the hand
closes on the block or can seen from several random demo-camera poses and lightings
(:func:`render_held`, :func:`generate_held`): a closed hand with its thumb hidden behind what it
holds is what the grasp timing hangs on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Callable

import numpy as np

from common import pinhole
from common.tasks import TASKS
from services.sim.api import (CameraPose, CameraSpec, Frame, Lighting, SceneConfig, SimConfig, SimNode, hand_aperture_range,
                              hand_keypoint_link, hand_trajectory, render_with_links, run_demonstration)

KEYPOINTS = ("wrist", "thumb_tip", "index_tip")  # what the detector finds (graph nodes)
MIN_APERTURE, MAX_APERTURE = hand_aperture_range()


@dataclass
class Samples:
    """Rendered frames and their labels (N frames, K keypoints)."""

    rgb: np.ndarray  # (N, H, W, 3) uint8
    depth: np.ndarray  # (N, H, W) float32 metres (0: invalid)
    uv: np.ndarray  # (N, K, 2) float32 pixels
    xyz: np.ndarray  # (N, K, 3) float64 table frame
    visible: np.ndarray  # (N, K) bool: the hand is what the camera sees at the keypoint
    K: np.ndarray  # (N, 3, 3)
    T: np.ndarray  # (N, 4, 4) camera pose in the table frame

    def __len__(self) -> int:
        return len(self.rgb)

    def __getitem__(self, sel) -> "Samples":
        """The frames ``sel`` (a slice, an index array or a mask) of every field."""
        return Samples(*(getattr(self, f)[sel] for f in FIELDS))

    @classmethod
    def concat(cls, parts: list["Samples"]) -> "Samples":
        return cls(*(np.concatenate([getattr(s, f) for s in parts]) for f in FIELDS))

    @classmethod
    def stack(cls, frames: dict[str, list]) -> "Samples":
        """From per-frame lists of every field (``empty_lists``)."""
        return cls(**{k: np.stack(v) for k, v in frames.items()})

    @classmethod
    def cached(cls, path: str | Path, make: Callable[[], "Samples"]) -> "Samples":
        """The samples of the npz ``path`` when it is there, else ``make()``'s, written there."""
        if Path(path).is_file():
            with np.load(path) as z:
                return cls(*(z[f] for f in FIELDS))
        data = make()
        np.savez(path, **{f: getattr(data, f) for f in FIELDS})
        return data


FIELDS = tuple(f.name for f in fields(Samples))


def empty_lists() -> dict[str, list]:
    return {k: [] for k in FIELDS}


def jitter_camera(rng: np.random.Generator, base: CameraPose, eye: float = 0.07, target: float = 0.04) -> CameraPose:
    """``base`` moved by up to ``eye`` / ``target`` metres per axis."""
    e = np.asarray(base.eye) + rng.uniform(-eye, eye, 3)
    e[2] = max(e[2], 0.2)
    t = np.asarray(base.target) + rng.uniform(-target, target, 3)
    return CameraPose(tuple(e.tolist()), tuple(t.tolist()), base.fov_deg + float(rng.uniform(-4, 4)), base.near, base.far)


# The demonstration camera's range the hand is trained and benched over: anywhere on a hemisphere about
# the workspace centre (the default camera's target), 0.3-0.6 m away, 30-70 degrees above the table,
# within 60 degrees of the default camera's azimuth (about 19 degrees, 0.56 m, 39 degrees up).
VIEW_DISTANCE_M = (0.3, 0.6)
VIEW_ELEVATION_DEG = (30.0, 70.0)
VIEW_AZIMUTH_DEG = 60.0
WIDE_VIEW_SHARE = 0.5  # of the training scenes' demo cameras: the rest jittered about the default (jitter_camera)


def view_pose(distance: float, elevation_deg: float, azimuth_deg: float, base: CameraPose | None = None) -> CameraPose:
    """The camera ``distance`` m from ``base``'s target, ``elevation_deg`` above the table, ``azimuth_deg`` from
    ``base``'s own azimuth about the vertical through its target, looking at that target."""
    base = base or SceneConfig().demo_camera
    t = np.asarray(base.target, float)
    d = np.asarray(base.eye, float) - t
    az = math.atan2(d[1], d[0]) + math.radians(azimuth_deg)
    el = math.radians(elevation_deg)
    e = t + distance * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return CameraPose(tuple(e.tolist()), tuple(t.tolist()), base.fov_deg, base.near, base.far)


def hemisphere_camera(rng: np.random.Generator, base: CameraPose | None = None) -> CameraPose:
    """A demo camera drawn uniformly over the viewpoint range (distance, elevation, azimuth), its
    target moved by up to 3 cm and its field of view by up to 4 degrees."""
    pose = view_pose(float(rng.uniform(*VIEW_DISTANCE_M)), float(rng.uniform(*VIEW_ELEVATION_DEG)),
                     float(rng.uniform(-VIEW_AZIMUTH_DEG, VIEW_AZIMUTH_DEG)), base)
    t = np.asarray(pose.target) + rng.uniform(-0.03, 0.03, 3)
    return CameraPose(pose.eye, tuple(t.tolist()), pose.fov_deg + float(rng.uniform(-4, 4)), pose.near, pose.far)


def random_variation(rng: np.random.Generator, camera: CameraPose | None = None, wide_share: float = 0.0) -> SceneConfig:
    """A random scene look: clutter, substitutions, colours, lighting, demo camera (``camera``, else with
    probability ``wide_share`` one over the whole viewpoint range, else the default jittered)."""
    d = rng.normal(size=3)
    d[2] = abs(d[2]) + 0.5
    light = Lighting(direction=tuple(d.tolist()), color=tuple(rng.uniform(0.8, 1.0, 3).tolist()),
                     ambient=float(rng.uniform(0.35, 0.8)), diffuse=float(rng.uniform(0.25, 0.6)),
                     specular=float(rng.uniform(0.0, 0.15)))

    def colour() -> tuple[float, float, float, float]:
        return (*rng.uniform(0.2, 0.85, 3).tolist(), 1.0)

    return SceneConfig(clutter=int(rng.integers(0, 5)), block=str(rng.choice(["octagon", "square"])),
                       can=str(rng.choice(["can", "tall_can"])), yaw_jitter=float(rng.uniform(0, 0.5)),
                       lighting=light, demo_table_color=colour() if rng.uniform() < 0.7 else None,
                       background_color=colour(), demo_camera=camera or _demo_camera(rng, wide_share))


def _demo_camera(rng: np.random.Generator, wide_share: float) -> CameraPose:
    # no draw for the choice when there is none to make: the streams of wide_share 0 stay as they were
    if wide_share > 0 and rng.uniform() < wide_share:
        return hemisphere_camera(rng)
    return jitter_camera(rng, SceneConfig().demo_camera)


# the hand's link that carries each keypoint (-1: the palm, which holds the sleeve too)
KEYPOINT_LINK = {n: hand_keypoint_link(n) for n in KEYPOINTS}


def label(frame: Frame, link: np.ndarray, keypoints: dict[str, np.ndarray], hand_body: int,
          names: tuple[str, ...] = KEYPOINTS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel keypoints, their 3D points and visibility: the keypoint's own link of the hand is
    what the camera sees somewhere in a 5x5 patch around it (the palm over a fingertip hides it)."""
    xyz = np.stack([keypoints[n] for n in names])
    uv, _ = pinhole.project(xyz, frame.K, frame.T_table_camera)
    h, w = frame.depth.shape
    vis = np.zeros(len(names), bool)
    for k, (u, v) in enumerate(uv):
        iu, iv = int(round(u)), int(round(v))
        if 0 <= iu < w and 0 <= iv < h:
            sl = (slice(max(iv - 2, 0), iv + 3), slice(max(iu - 2, 0), iu + 3))
            vis[k] = bool(np.any((frame.segmentation[sl] == hand_body) & (link[sl] == KEYPOINT_LINK[names[k]])))
    return uv.astype(np.float32), xyz, vis


def render_scene(node: SimNode, rng: np.random.Generator, task: str, seed: int, n_poses: int,
                 side_prob: float = 0.25, wide_share: float = 0.0) -> Samples:
    """``n_poses`` renders of one random scene of ``task`` with the hand in random poses."""
    variation = random_variation(rng, wide_share=wide_share)
    node.reset(task, seed, variation, rig="demo")
    scene = node.scene
    script = hand_trajectory(node)
    hand = scene.hand
    out = empty_lists()
    side = jitter_camera(rng, SceneConfig().side_camera) if rng.uniform() < side_prob else None
    for _ in range(n_poses):
        if rng.uniform() < 0.6:  # near the task's own trajectory
            row = script[int(rng.integers(len(script)))]
            grip = row[:3] + rng.normal(0, 0.02, 3)
            yaw, tilt = row[3] + rng.normal(0, 0.25), row[4] + rng.normal(0, 0.1)
            aperture = row[5] if rng.uniform() < 0.5 else rng.uniform(MIN_APERTURE, MAX_APERTURE)
        else:  # anywhere over the workspace
            grip = np.array([rng.uniform(-0.22, 0.25), rng.uniform(-0.25, 0.25), rng.uniform(0.0, 0.22)])
            yaw, tilt = rng.uniform(-math.pi, math.pi), rng.normal(0, 0.25) if rng.uniform() < 0.85 else rng.uniform(0, 2.2)
            aperture = rng.uniform(MIN_APERTURE, MAX_APERTURE)
        grip[2] = max(grip[2], 0.005)
        hand.teleport(grip, float(yaw), float(tilt), float(aperture))
        spec = CameraSpec.from_pose("side", side) if side is not None else node.camera_spec("front")
        frame, link = render_with_links(node, spec)
        uv, xyz, vis = label(frame, link, hand.keypoints(), hand.body)
        for k, v in (("rgb", frame.rgb), ("depth", frame.depth), ("uv", uv), ("xyz", xyz), ("visible", vis),
                     ("K", frame.K), ("T", frame.T_table_camera)):
            out[k].append(v)
    return Samples.stack(out)


def render_demo(node: SimNode, rng: np.random.Generator, task: str, seed: int, every: int = 1, wide_share: float = 0.0) -> Samples:
    """Every ``every``-th frame of a whole scripted demonstration (physics: objects really held)."""
    out = empty_lists()
    for t, hs in enumerate(run_demonstration(node, task, seed, random_variation(rng, wide_share=wide_share))):
        if t % every:
            continue
        frame, link = render_with_links(node, node.camera_spec("front"))
        uv, xyz, vis = label(frame, link, hs.keypoints, node.scene.hand.body)
        for k, v in (("rgb", frame.rgb), ("depth", frame.depth), ("uv", uv), ("xyz", xyz), ("visible", vis),
                     ("K", frame.K), ("T", frame.T_table_camera)):
            out[k].append(v)
    return Samples.stack(out)


HOLDING_TASKS = ("stack", "stack-simple", "pour", "push-straight-grasped")  # the hand closes on something


def render_held(node: SimNode, rng: np.random.Generator, task: str, seed: int, views: int = 3,
                open_every: int = 4, wide_share: float = 0.0) -> Samples:
    """A whole scripted demonstration (physics: the block or can really held) rendered from
    ``views`` random demo-camera poses (and lightings) in every frame where the hand holds or
    closes on something (aperture below its full opening), and from one in every
    ``open_every``-th other frame.

    Why: a hand closed on a block or can, its thumb hidden behind it, is what the grasp timing
    hangs on, yet the random-pose scenes never put an object between the fingers and the whole
    demonstrations show each held frame from one camera only; the aperture head read such hands
    at held-out camera poses 1-1.5 cm too wide (inside the hysteresis band: late or spurious
    grasps)."""
    from dataclasses import replace

    base = random_variation(rng)
    out = empty_lists()
    for t, hs in enumerate(run_demonstration(node, task, seed, base)):
        closing = hs.grasping is not None or hs.aperture < MAX_APERTURE - 0.003
        n = views if closing else int(t % open_every == 0)
        for _ in range(n):
            look = random_variation(rng, wide_share=wide_share)
            node.variation = replace(base, lighting=look.lighting)
            spec = CameraSpec.from_pose("front", look.demo_camera)
            frame, link = render_with_links(node, spec)
            uv, xyz, vis = label(frame, link, hs.keypoints, node.scene.hand.body)
            for k, v in (("rgb", frame.rgb), ("depth", frame.depth), ("uv", uv), ("xyz", xyz), ("visible", vis),
                         ("K", frame.K), ("T", frame.T_table_camera)):
                out[k].append(v)
        node.variation = base
    return Samples.stack(out)


def generate_held(n_demos: int, seed: int, views: int = 3, progress: bool = False,
                  tasks: tuple[str, ...] = HOLDING_TASKS, wide_share: float = 0.0) -> Samples:
    """:func:`render_held` of ``n_demos`` demonstrations (``tasks`` in turn, scene seeds ``seed``..)."""
    from tqdm import tqdm

    rng = np.random.default_rng(seed)
    parts = []
    with SimNode(SimConfig()) as node:
        for i in tqdm(range(n_demos), desc="render held objects", disable=not progress):
            parts.append(render_held(node, rng, tasks[i % len(tasks)], seed + i, views, wide_share=wide_share))
    return Samples.concat(parts)


def generate(n_scenes: int, poses_per_scene: int = 10, seed: int = 1000, progress: bool = False,
             tasks: tuple[str, ...] = tuple(TASKS), n_demos: int = 0, wide_share: float = 0.0) -> Samples:
    """Renders of ``n_scenes`` random scenes (tasks in turn, scene seeds from ``seed`` on) and of
    ``n_demos`` whole demonstrations (seeds after those), every other frame."""
    from tqdm import tqdm

    rng = np.random.default_rng(seed)
    parts = []
    with SimNode(SimConfig()) as node:
        for i in tqdm(range(n_scenes), desc="render hands", disable=not progress):
            parts.append(render_scene(node, rng, tasks[i % len(tasks)], seed + i, poses_per_scene, wide_share=wide_share))
        for i in tqdm(range(n_demos), desc="render demonstrations", disable=not progress):
            parts.append(render_demo(node, rng, tasks[i % len(tasks)], seed + n_scenes + i, every=2, wide_share=wide_share))
    return Samples.concat(parts)
