"""The TCN baseline's training videos, made in the simulator (``services/sim/api.py``, the one
import of the simulator a service may make, for training data).

As the paper's section 4: per task 10 sequences in the task's scene, 5 of the human(-like hand)
demonstrating and 5 of the robot executing, each seen at once from several cameras (the
multi-view TCN). The robot "executes the task" by following the demonstrator's scripted hand
path from its own start, with noise (the gripper opening and closing with the hand, the yaw or tilt
turning with it): a scripted stand-in for the paper's robot recordings, made from the simulator's
script (training data, never a run's input). Views per step: the demonstration camera, the robot's
front camera and one drawn around them (eye within 8 cm, target within 3 cm), so the embedding is
taught that the two rigs' cameras see the same moment alike.

Scene seeds 5000-5099 (``SEEDS``): disjoint from the hands model's (1000-1335, 3000-3047), the
validation demonstrations' (2000-2005), ``bench/imitate.py``'s (101-103), Table 1's (301-) and the tests'.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

SEED0 = 5000  # the first training sequence's scene seed
SEEDS = range(5000, 5100)
OPEN_APERTURE = 0.06  # m: a hand opening above this opens the robot's gripper (stack tasks)


@dataclass
class Sequences:
    """(N, T+1, V, H, W, 3) uint8 frames: N sequences, T+1 steps, V views; ``kinds`` "demo"/"robot" per sequence."""

    rgb: np.ndarray
    kinds: list[str]
    seeds: list[int]


def _views(api, rng: np.random.Generator) -> list:
    s = api.SceneConfig()
    rc, dc = s.robot_camera, s.demo_camera
    base = rc if rng.random() < 0.5 else dc
    eye = np.asarray(base.eye) + rng.uniform(-0.08, 0.08, 3)
    target = np.asarray(base.target) + rng.uniform(-0.03, 0.03, 3)
    drawn = api.CameraPose(eye=tuple(eye), target=tuple(target), fov_deg=base.fov_deg)
    return [api.CameraSpec.from_pose(f"view{i}", pose) for i, pose in enumerate((dc, rc, drawn))]


def _render(api, node, specs) -> np.ndarray:
    return np.stack([api.render_with_links(node, spec)[0].rgb for spec in specs])


def _robot_action(task_space: str, traj: np.ndarray, t: int, ee0: np.ndarray, ee: np.ndarray, rng: np.random.Generator,
                  limits: tuple[float, float]) -> np.ndarray:
    max_t, max_r = limits
    a = np.zeros(4)
    a[:3] = np.clip(traj[t + 1, :3] - traj[0, :3] + ee0 - ee + rng.normal(0, 0.004, 3), -max_t, max_t)
    if task_space == "xyz+gripper":
        a[3] = 1.0 if traj[t + 1, 5] > OPEN_APERTURE else 0.0
    elif task_space == "xyz+tilt":
        a[3] = np.clip(traj[t + 1, 4] - traj[t, 4], -max_r, max_r)
    else:
        a[3] = np.clip(traj[t + 1, 3] - traj[t, 3] + rng.normal(0, 0.02), -max_r, max_r)
    return a


def make_sequences(task: str, variation: dict | None = None, demos: int = 5, robots: int = 5, seed0: int = SEED0,
                   progress: Callable[[str], None] = lambda s: None) -> Sequences:
    """``demos`` hand demonstrations and ``robots`` robot executions of ``task`` in ``variation``,
    at scene seeds ``seed0`` ... (one per sequence), each rendered from three views per step."""
    from common.tasks import get_task
    from services.sim import api

    if seed0 not in SEEDS or seed0 + demos + robots - 1 not in SEEDS:
        raise ValueError(f"seed0 {seed0}: the TCN's training seeds are {SEEDS.start}-{SEEDS.stop - 1}")
    settings = get_task(task)
    rng = np.random.default_rng(seed0)
    out, kinds, seeds = [], [], []
    node = api.SimNode(api.SimConfig())
    try:
        for k in range(demos + robots):
            seed = seed0 + k
            specs = _views(api, rng)
            frames = []
            if k < demos:
                for _ in api.run_demonstration(node, task, seed, variation):
                    frames.append(_render(api, node, specs))
                kinds.append("demo")
            else:
                node.reset(task, seed, variation, rig="demo")
                traj = api.hand_trajectory(node)
                state = node.reset(task, seed, variation, rig="robot")
                ee0 = np.asarray(state.ee_position, float)
                frames.append(_render(api, node, specs))
                for t in range(settings.episode_length):
                    ee = np.asarray(node.robot_state().ee_position, float)
                    node.step(_robot_action(settings.action_space.value, traj, t, ee0, ee, rng,
                                            (settings.max_translation, settings.max_rotation)))
                    frames.append(_render(api, node, specs))
                kinds.append("robot")
            out.append(np.stack(frames))
            seeds.append(seed)
            progress(f"sequence {k + 1}/{demos + robots} ({kinds[-1]}, seed {seed}): {len(frames)} steps x {len(specs)} views")
    finally:
        node.close()
    return Sequences(np.stack(out), kinds, seeds)
