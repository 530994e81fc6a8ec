"""The robot's own part of the controller's state, from a ``RobotState``: one definition that the
controller's stand-in envs and the graph service (which puts the graph part after it) share.

Layout: joints 0-6, end-effector xyz 7-9, yaw 10, tilt 11, gripper opening 12 (``ROBOT_DIM`` = 13).
"""

from __future__ import annotations

import numpy as np

JOINTS = tuple(range(0, 7))
EE = (7, 8, 9)
YAW, TILT, GRIPPER = 10, 11, 12
ROBOT_DIM = 13


def robot_features(msg) -> np.ndarray:
    """The state vector of a RobotState: joints (7), ee xyz (3), yaw, tilt, gripper opening."""
    joints = np.zeros(7)
    n = min(7, msg.joint_positions.size)
    joints[:n] = msg.joint_positions[:n]
    return np.concatenate([joints, msg.ee_position, [msg.ee_yaw, msg.ee_tilt, msg.gripper]]).astype(np.float64)
