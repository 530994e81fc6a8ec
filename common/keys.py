"""Every Zenoh key the project uses, built in one place.

Layout::

    veg/<rig>/<service>/<stream...>              data streams
    veg/<rig>/@rpc/<service>/<procedure>         request/reply (queryables)
    veg/<rig>/@alive/<service>/<instance>        liveliness tokens

A *rig* is one workspace: the demonstrator's (``demo``) or the robot's (``robot``).
Chunks that start with ``@`` are verbatim in Zenoh: wildcards never match them, so a
recorder subscribed to ``veg/<rig>/**`` sees the data streams only, never RPC traffic or
liveliness tokens.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "veg"
RPC = "@rpc"
ALIVE = "@alive"
RIGS = ("demo", "robot")

_CHUNK = re.compile(r"^[a-z0-9][a-z0-9_.-]*$")


class KeyFormatError(ValueError):
    """A key or key part that does not follow the layout."""


def _check(kind: str, value: str) -> str:
    if not isinstance(value, str) or not _CHUNK.match(value):
        raise KeyFormatError(
            f"bad {kind} {value!r}: use lower-case letters, digits, '_', '-' or '.', "
            "starting with a letter or digit"
        )
    return value


def check_rig(rig: str) -> str:
    """``rig`` itself if it is a valid rig name (any chunk; ``demo`` and ``robot`` by convention)."""
    return _check("rig", rig)


def rig_kind(rig: str) -> str:
    """``demo`` or ``robot``: the kind of workspace a simulator rig is (``demo``, ``robot``, or a
    numbered worker of either: ``robot-1``, ``demo-2``). The one place this rule lives."""
    check_rig(rig)
    for kind in RIGS:
        if rig == kind or rig.startswith(kind + "-"):
            return kind
    raise KeyFormatError(f"rig {rig!r}: a simulator rig is demo or robot (or robot-N, demo-N for parallel workers)")


def stream(rig: str, service: str, *parts: str) -> str:
    """``veg/<rig>/<service>/<parts...>``, e.g. ``stream("robot", "camera", "front", "rgbd")``."""
    if not parts:
        raise KeyFormatError("a stream key needs at least one stream part after the service")
    return "/".join([ROOT, check_rig(rig), _check("service", service), *(_check("stream part", p) for p in parts)])


def rpc(rig: str, service: str, procedure: str) -> str:
    """``veg/<rig>/@rpc/<service>/<procedure>``."""
    return f"{ROOT}/{check_rig(rig)}/{RPC}/{_check('service', service)}/{_check('procedure', procedure)}"


def alive(rig: str, service: str, instance: str) -> str:
    """``veg/<rig>/@alive/<service>/<instance>``."""
    return f"{ROOT}/{check_rig(rig)}/{ALIVE}/{_check('service', service)}/{_check('instance', instance)}"


def alive_pattern(rig: str | None = None) -> str:
    """Key expression matching every liveliness token, of one rig or of all."""
    return f"{ROOT}/{check_rig(rig) if rig else '*'}/{ALIVE}/*/*"


def rig_streams(rig: str | None = None) -> str:
    """Key expression matching every data stream of one rig (or of all rigs)."""
    return f"{ROOT}/{check_rig(rig) if rig else '*'}/**"


@dataclass(frozen=True)
class AliveToken:
    rig: str
    service: str
    instance: str

    @classmethod
    def parse(cls, key: str) -> "AliveToken":
        parts = key.split("/")
        if len(parts) != 5 or parts[0] != ROOT or parts[2] != ALIVE:
            raise KeyFormatError(f"not a liveliness key: {key!r}")
        return cls(parts[1], parts[3], parts[4])


def remap_rig(key: str, rig: str) -> str:
    """The same key on another rig: ``veg/robot/camera/front/rgbd`` -> ``veg/demo/camera/front/rgbd``."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise KeyFormatError(f"not a veg key: {key!r}")
    parts[1] = check_rig(rig)
    return "/".join(parts)


# The streams of the first stage, named once here so that services and tests agree.
def camera_rgbd(rig: str, camera: str) -> str:
    return stream(rig, "camera", camera, "rgbd")


def sim_robot_state(rig: str) -> str:
    return stream(rig, "sim", "robot", "state")


def sim_action(rig: str) -> str:
    return stream(rig, "sim", "robot", "action")


def sim_ground_truth(rig: str) -> str:
    """Simulator ground truth (object poses, hand keypoints): for evaluation only, never for perception."""
    return stream(rig, "sim", "groundtruth", "scene")


def sim_episode(rig: str) -> str:
    return stream(rig, "sim", "episode")


def objects_detections(rig: str, camera: str) -> str:
    """The objects service's detections in ``camera``'s frames."""
    return stream(rig, "objects", camera, "detections")


def hands_keypoints(rig: str, camera: str) -> str:
    """The demonstrator's hand keypoints seen by ``camera`` (services/hands: ``HandKeypoints``)."""
    return stream(rig, "hands", camera, "keypoints")


def tcn_embedding(rig: str, camera: str) -> str:
    """The TCN baseline's embedding of each frame of one camera (``Embedding``, services/tcn)."""
    return stream(rig, "tcn", camera, "embedding")


def descriptors_image(rig: str, camera: str) -> str:
    """Dense descriptor images of one camera (``DescriptorImage``), one per frame the service took."""
    return stream(rig, "descriptors", camera, "image")


def graph_state(rig: str) -> str:
    """The graph service's state per step of ``rig``'s episodes (``GraphState``)."""
    return stream(rig, "graph", "state")


def groundtruth_objects(rig: str, camera: str) -> str:
    """NAMED ORACLE perception (``--perception groundtruth``): object nodes from the simulator's ground
    truth as ``ObjectDetections`` with the camera frame's header, where learned perception puts
    ``objects_detections``. Evaluation and named ablations only."""
    return stream(rig, "sim", "groundtruth", "objects", camera, "detections")


def groundtruth_hands(rig: str, camera: str) -> str:
    """NAMED ORACLE perception: the simulated hand's keypoints as ``HandKeypoints`` with the frame's header."""
    return stream(rig, "sim", "groundtruth", "hands", camera, "keypoints")
