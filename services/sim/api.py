"""The simulator as a library: the one module of ``services/sim`` that other services may import.

Other services run the simulator in-process only to make training data (objects, hands and
descriptors), to render a scene they must see before a run (registration) or for the named
oracle harness; at run time they talk to ``veg sim`` over the bus. Everything they use of the
simulator is named here, so its internals can change without reaching into them
(``tests/test_boundaries.py`` holds every service to it).

Each name in ``__all__`` says in one line what it is. Objects a :class:`SimNode` hands out are
part of it too: its ``scene``'s ``robot`` (``PandaArm``: ``teleport``, ``ee_pose``, ``hand_pose``)
and ``hand`` (``HandDemonstrator``: ``teleport``, ``keypoints``, ``body``), its ``bc`` (the
PyBullet client of its world) and ``variation`` (the episode's :class:`SceneConfig`).
"""

from __future__ import annotations

import numpy as np
from services.sim.quiet import import_pybullet as _import_pybullet

from services.sim import camera as _cam
from services.sim import demos as _demos
from services.sim import hand as _hand
from services.sim import node as _node
from services.sim import objects as _obj
from services.sim import tasks as _tasks
from services.sim.camera import CameraSpec, Frame, look_at
from services.sim.config import CameraPose, Lighting, SceneConfig, SimConfig, SimServiceConfig, parse_overrides
from services.sim.node import SimNode, run_demonstration
from services.sim.service import frame_message, ground_truth_message

p = _import_pybullet()

__all__ = [
    "CameraPose",  # a camera's eye, target, field of view and clip planes (SceneConfig's cameras)
    "CameraSpec",  # a camera to render: name, intrinsics settings and table-frame pose (CameraSpec.from_pose)
    "Frame",  # a render: rgb, depth (m), K, T_table_camera and the optional segmentation by body id
    "Lighting",  # a scene's light (SceneConfig.lighting)
    "SceneConfig",  # a scene's variation: clutter, substitutions, colours, lighting, cameras (SceneConfig.from_dict)
    "SimConfig",  # the world's settings: image size, renderer, physics sub-steps
    "SimNode",  # one simulated workspace in-process: reset, step, demo_step, render, ground_truth
    "SimServiceConfig",  # the settings of `veg sim` (for commands that start it)
    "frame_message",  # a render as the RGBDFrame message `veg sim` publishes
    "ground_truth_message",  # SimNode.ground_truth() as the GroundTruth message (evaluation only)
    "hand_aperture_range",  # (min, max) thumb-index opening of the simulated hand (m)
    "hand_keypoint_link",  # the simulated hand's link that carries a keypoint (for labels from the link mask)
    "hand_trajectory",  # the scripted hand trajectory of the node's demonstration episode
    "layout_positions",  # role -> nominal xy of a task's objects
    "look_at",  # T_table_camera (OpenCV axes) of a camera at an eye looking at a target
    "object_geometry",  # footprint radius, height and half width of a task object by its scene name
    "parse_overrides",  # ["KEY=VALUE", ...] -> the nested dict SceneConfig.from_dict takes
    "render_with_links",  # a render plus the link index of each pixel's body
    "run_demonstration",  # reset a node to the demo rig and yield the hand's state per step
    "wrist_camera_in_hand",  # T_hand_camera of the robot's wrist camera
]

_GEOMETRY = {"yellow_octagon": _obj.OCTAGON, "orange_square": _obj.SQUARE, "can": _obj.CAN, "tall_can": _obj.TALL_CAN,
             "purple_ring": _obj.RING, "mug": _obj.MUG}


def wrist_camera_in_hand() -> np.ndarray:
    """T_hand_camera: the wrist camera's fixed pose in the Panda hand's frame (``SimNode.camera_spec("wrist")``)."""
    return look_at(_node.WRIST_EYE, _node.WRIST_LOOK, up=(-1.0, 0.0, 0.0))


def layout_positions(task: str) -> dict[str, np.ndarray]:
    """Role (block, ring, can, mug) -> table-frame xy where ``task`` lays that object out before a seed perturbs it."""
    return {role: np.asarray(xy, float) for role, xy in _tasks.LAYOUTS[task].objects.items()}


def object_geometry(name: str) -> _obj.Geometry:
    """The size of the task object ``name`` (the scenes' names: yellow_octagon, orange_square, purple_ring, can,
    tall_can, mug): ``radius`` of its footprint, ``height``, ``half_width`` a gripper closes on (m)."""
    if name not in _GEOMETRY:
        raise ValueError(f"object {name!r}: expected one of {', '.join(_GEOMETRY)}")
    return _GEOMETRY[name]


def hand_trajectory(node: SimNode) -> np.ndarray:
    """(episode_length + 1, 6) rows [x, y, z, yaw, tilt, aperture] of the hand's scripted demonstration in the
    node's current (demo rig) episode: what ``demo_step`` follows."""
    return _demos.trajectory(_demos.hand_script(node.scene, node.variation), node.settings.episode_length)


def hand_aperture_range() -> tuple[float, float]:
    """(smallest, largest) distance between the simulated hand's thumb and index tips (m)."""
    return _hand.MIN_APERTURE, _hand.MAX_APERTURE


def hand_keypoint_link(name: str) -> int:
    """The link of the simulated hand that carries keypoint ``name`` (``wrist``: -1, the palm, which holds the
    sleeve too; ``<finger>_tip``: that finger's link), as :func:`render_with_links` labels pixels."""
    if name not in _hand.KEYPOINTS:
        raise ValueError(f"hand keypoint {name!r}: expected one of {', '.join(_hand.KEYPOINTS)}")
    return _hand.KEYPOINTS.index(name) - 1  # the wrist, then the tips of the fingers in link order


def render_with_links(node: SimNode, spec: CameraSpec) -> tuple[Frame, np.ndarray]:
    """A frame of ``spec`` as ``SimNode.render`` makes it (with the segmentation), plus the mask's link
    indices ((H, W) int64: -1 a body's base, -2 no body)."""
    w, h, light = node.config.width, node.config.height, node.variation.lighting
    _, _, rgba, zbuf, seg = node.bc.getCameraImage(
        w, h, _cam.view_matrix(spec.T_table_camera), _cam.projection_matrix(w, h, spec.fov_deg, spec.near, spec.far),
        lightDirection=list(light.direction), lightColor=list(light.color), lightAmbientCoeff=light.ambient,
        lightDiffuseCoeff=light.diffuse, lightSpecularCoeff=light.specular, shadow=int(light.shadows),
        renderer=node._renderer, flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX)
    seg = np.asarray(seg, np.int64).reshape(h, w)
    body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
    link = np.where(seg >= 0, (seg >> 24) - 1, -2)
    depth = _cam.linearize_depth(np.asarray(zbuf).reshape(h, w), spec.near, spec.far)
    rgb = np.ascontiguousarray(np.asarray(rgba, np.uint8).reshape(h, w, 4)[..., :3])
    return Frame(spec.name, rgb, depth, _cam.intrinsics(w, h, spec.fov_deg), spec.T_table_camera.copy(),
                 body.astype(np.int32)), link
