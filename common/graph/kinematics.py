"""Robot nodes from the published robot state, by forward kinematics, not by vision.

``RobotState`` (common.messages) carries ``ee_position`` and ``ee_quaternion`` of the Panda's
``panda_grasptarget`` frame (fixed to ``panda_hand``, 10.5 cm along its z axis, the point
between the finger pads) and ``gripper``, the distance between the fingers. The fingertips
are not in the state; in the Panda URDF both finger joints slide along the hand's y axis
(finger 1, "left", along +y; finger 2, "right", along -y), each by half the opening, so the
pad centres are::

    left_tip  = ee_position + (gripper / 2) * R[:, 1]
    right_tip = ee_position - (gripper / 2) * R[:, 1]
    centre    = ee_position

with R the rotation of ``ee_quaternion`` (x, y, z, w). ``tests/services/graph`` checks this
against pybullet's own link frames of the fingers.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


OPENING_SLACK = 3e-3  # closed fingers in contact read below 0 (joint penetration; -1.1 mm seen on push-straight-grasped): clipped to 0


def gripper_nodes(ee_position: np.ndarray, ee_quaternion: np.ndarray, gripper: float) -> dict[str, np.ndarray]:
    """``left_tip``, ``right_tip`` and ``centre`` (table frame) of a parallel gripper."""
    pos = np.asarray(ee_position, float)
    q = np.asarray(ee_quaternion, float)
    if pos.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(pos)) and np.all(np.isfinite(q))):
        raise ValueError(f"gripper pose: need finite position (3,) and quaternion (4,), got {pos} {q}")
    if not np.isfinite(gripper) or gripper < -OPENING_SLACK:
        raise ValueError(f"gripper opening {gripper}: must be a finite distance >= 0 (m)")
    gripper = max(float(gripper), 0.0)
    if abs(np.linalg.norm(q) - 1.0) > 1e-3:
        raise ValueError(f"gripper quaternion {q.tolist()} is not unit length")
    y = Rotation.from_quat(q).as_matrix()[:, 1]
    half = 0.5 * float(gripper) * y
    return {"left_tip": pos + half, "right_tip": pos - half, "centre": pos.copy()}


def robot_nodes(state) -> dict[str, np.ndarray]:
    """Gripper nodes of a ``common.messages.RobotState`` (or the sim's RobotState)."""
    return gripper_nodes(state.ee_position, state.ee_quaternion, state.gripper)
