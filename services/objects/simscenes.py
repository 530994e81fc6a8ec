"""Frames of the simulated workspace for training and evaluation, rendered in-process.

* :func:`training_pair` - the scene of an episode at t = 0 and the same view of the **empty
  workspace**: the objects' bodies are removed from the world (the robot or the hand, the
  table and the floor stay), which is what a user does by taking one picture of the empty
  table. The simulator's files are untouched; the episode is reset afterwards.
* :func:`episode_frames` - frames along a demonstration (the hand moving and occluding) or a
  robot episode (scripted actions, the gripper in front of objects), each with the
  simulator's segmentation and object poses as **evaluation ground truth** (``EvalTruth``):
  never an input to training or detection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.messages import RGBDFrame
from services.sim.api import SimNode, frame_message


@dataclass
class EvalTruth:
    """Simulator ground truth of one frame, for evaluation only."""

    segmentation: np.ndarray  # (H, W) int32 body ids, -1 none
    bodies: dict[str, int]  # object name -> body id
    centres: dict[str, np.ndarray]  # object name -> geometric centre (table frame)

    def mask(self, name: str) -> np.ndarray:
        return self.segmentation == self.bodies[name]


def _frame(node: SimNode, camera: str, seq: int, segmentation: bool = False):
    f = node.render(camera, segmentation=segmentation)
    msg = frame_message(f, 0)
    msg.header.seq = seq
    return msg, f


def _truth(node: SimNode, f) -> EvalTruth:
    names = dict(node.scene.names)
    poses = node.object_poses()
    return EvalTruth(f.segmentation, names, {n: np.asarray(poses[n][:3]) for n in names})


def task_objects(node: SimNode) -> list[str]:
    """The task's objects in the current episode (role order), without spheres and distractors."""
    return [node.scene.roles[r] for r in sorted(node.scene.roles)]


def training_pair(node: SimNode, task: str, seed: int, rig: str, variation: dict | None = None,
                  camera: str = "front") -> tuple[RGBDFrame, RGBDFrame, RGBDFrame, EvalTruth]:
    """(objects frame, empty-workspace frame, bare-table frame, evaluation truth of the objects frame).

    The empty workspace keeps the hand or the robot where it is; the bare table has it removed
    too (its difference to the empty workspace is the hand's or gripper's mask, the occluder
    the synthetic data pastes in front of objects).
    """
    node.reset(task, seed, variation, rig=rig)
    full, f = _frame(node, camera, 0, segmentation=True)
    truth = _truth(node, f)
    for body in node.scene.names.values():
        node.bc.removeBody(body)
    empty, _ = _frame(node, camera, 1)
    node.bc.removeBody(node.scene.robot.body if rig == "robot" else node.scene.hand.body)
    bare, _ = _frame(node, camera, 2)
    node.reset(task, seed, variation, rig=rig)  # leave a whole world behind
    return full, empty, bare, truth


def episode_frames(node: SimNode, task: str, seed: int, rig: str, variation: dict | None = None,
                   camera: str = "front", every: int = 1, steps: int | None = None,
                   actions=None) -> list[tuple[RGBDFrame, EvalTruth]]:
    """Frames (with evaluation truth) of a demonstration (``rig="demo"``) or of a robot episode
    driven by ``actions(node, state, k)`` (default: the scripted ground-truth stacking motion is
    not needed; a sweep of the gripper over the objects)."""
    out = []
    state = node.reset(task, seed, variation, rig=rig)
    n = node.episode_length if steps is None else min(steps, node.episode_length)
    for k in range(n + 1):
        if k % every == 0:
            msg, f = _frame(node, camera, k, segmentation=True)
            out.append((msg, _truth(node, f)))
        if k == n:
            break
        if rig == "demo":
            state = node.demo_step()
        else:
            a = actions(node, state, k) if actions is not None else _sweep(node, state, k)
            state = node.step(a)
    return out


def _sweep(node: SimNode, state, k: int) -> np.ndarray:
    """A robot motion that passes the gripper low over the task objects in turn (occlusion)."""
    names = task_objects(node)
    poses = node.object_poses()
    target = np.asarray(poses[names[(k // 6) % len(names)]][:3]) + np.array([0.0, 0.0, 0.09])
    d = np.clip(target - state.ee_position, -0.03, 0.03)
    return np.array([d[0], d[1], d[2], 0.0 if node.settings.action_space.name != "STACK" else 1.0])
