"""Franka Panda arm with its parallel gripper: IK-based Cartesian control.

The end-effector point is ``panda_grasptarget`` (between the finger pads). Two hand
orientation modes:

* ``"down"``: the hand points down, rotated by ``yaw`` about the vertical
  (q = Rz(yaw) Rx(pi)); used for pushing and stacking.
* ``"side"``: the hand points along +x (horizontal, fingers closing along y) and is
  tilted by ``tilt`` about the table's x axis (q = Rx(tilt) Ry(pi/2)); used for pouring,
  where the tilt rolls the held can towards -y.
"""

from __future__ import annotations

import math
import os

import numpy as np
from services.sim.quiet import import_pybullet

import pybullet_data

p = import_pybullet()

ARM_JOINTS = tuple(range(7))
FINGER_JOINTS = (9, 10)
HAND_LINK = 8
EE_LINK = 11
FINGER_MAX = 0.04  # per finger (m); full opening 8 cm
ARM_FORCES = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
REST_POSE = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785)
BASE_POSITION = (-0.55, 0.0, 0.0)
FINGERTIP_DEPTH = 0.0578  # finger link origin to the pad's tip along the approach axis (m)


def orientation(mode: str, angle: float) -> np.ndarray:
    """End-effector quaternion (x, y, z, w) for orientation ``mode`` and its angle."""
    if mode == "down":
        return np.asarray(p.getQuaternionFromEuler([math.pi, 0.0, angle]))
    if mode == "side":
        q0 = p.getQuaternionFromEuler([0.0, math.pi / 2, 0.0])
        qt = p.getQuaternionFromEuler([angle, 0.0, 0.0])
        return np.asarray(p.multiplyTransforms([0, 0, 0], qt, [0, 0, 0], q0)[1])
    raise ValueError(f"unknown orientation mode {mode!r}; known: down, side")


def yaw_of(quat) -> float:
    """Yaw of a "down" hand: the heading of the hand's x axis in the table plane."""
    R = np.asarray(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
    return float(math.atan2(R[1, 0], R[0, 0]))


def tilt_of(quat) -> float:
    """Tilt of a "side" hand about the table x axis (0: fingers' y axis horizontal)."""
    R = np.asarray(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
    y = R[:, 1]  # finger axis; Rx(tilt) e_y = (0, cos, sin)
    return float(math.atan2(y[2], y[1]))


class PandaArm:
    """A Panda on the table at :data:`BASE_POSITION`, driven by IK + joint position control."""

    def __init__(self, bc) -> None:
        self.bc = bc
        path = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")
        self.body = bc.loadURDF(path, BASE_POSITION, useFixedBase=True,
                                flags=p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT)
        info = [bc.getJointInfo(self.body, j) for j in range(bc.getNumJoints(self.body))]
        movable = [j for j, i in enumerate(info) if i[2] != p.JOINT_FIXED]
        self._lower = [info[j][8] for j in movable]
        self._upper = [info[j][9] for j in movable]
        self._ranges = [u - l for l, u in zip(self._lower, self._upper)]
        self._rest = list(REST_POSE) + [FINGER_MAX, FINGER_MAX]
        for j in FINGER_JOINTS:
            bc.changeDynamics(self.body, j, lateralFriction=1.5, spinningFriction=0.01)
        self.finger_target = FINGER_MAX

    # --- kinematics -------------------------------------------------------------------
    def ik(self, pos, quat) -> np.ndarray:
        q = self.bc.calculateInverseKinematics(
            self.body, EE_LINK, list(pos), list(quat), lowerLimits=self._lower,
            upperLimits=self._upper, jointRanges=self._ranges, restPoses=self._rest,
            maxNumIterations=60, residualThreshold=1e-5)
        return np.asarray(q[:7])

    def teleport(self, pos, quat, finger: float) -> None:
        """Put the arm at an IK solution for (pos, quat) instantly (used at reset)."""
        for j, v in zip(ARM_JOINTS, REST_POSE):
            self.bc.resetJointState(self.body, j, v)
        for _ in range(4):  # iterate: IK converges better from a nearby configuration
            q = self.ik(pos, quat)
            for j, v in zip(ARM_JOINTS, q):
                self.bc.resetJointState(self.body, j, float(v))
        for j in FINGER_JOINTS:
            self.bc.resetJointState(self.body, j, finger)
        self.command_joints(q)
        self.set_gripper(finger)

    def command_joints(self, q: np.ndarray) -> None:
        self.bc.setJointMotorControlArray(
            self.body, list(ARM_JOINTS), p.POSITION_CONTROL, targetPositions=list(map(float, q)),
            forces=list(ARM_FORCES), positionGains=[0.2] * 7, velocityGains=[1.0] * 7)

    def command_pose(self, pos, quat) -> None:
        self.command_joints(self.ik(pos, quat))

    def set_gripper(self, finger: float, force: float = 40.0) -> None:
        """Per-finger opening target in [0, FINGER_MAX] metres."""
        self.finger_target = float(np.clip(finger, 0.0, FINGER_MAX))
        self.bc.setJointMotorControlArray(
            self.body, list(FINGER_JOINTS), p.POSITION_CONTROL,
            targetPositions=[self.finger_target] * 2, forces=[force] * 2, positionGains=[0.3] * 2)

    # --- state ------------------------------------------------------------------------
    def joint_positions(self) -> np.ndarray:
        return np.array([s[0] for s in self.bc.getJointStates(self.body, list(ARM_JOINTS))])

    def finger_opening(self) -> float:
        """Distance between the fingers (m), 0 closed .. 0.08 open."""
        return float(sum(s[0] for s in self.bc.getJointStates(self.body, list(FINGER_JOINTS))))

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        s = self.bc.getLinkState(self.body, EE_LINK, computeForwardKinematics=True)
        return np.asarray(s[4]), np.asarray(s[5])

    def hand_pose(self) -> tuple[np.ndarray, np.ndarray]:
        s = self.bc.getLinkState(self.body, HAND_LINK, computeForwardKinematics=True)
        return np.asarray(s[4]), np.asarray(s[5])

    def fingertips(self) -> dict[str, np.ndarray]:
        """Table-frame tips of the two fingers: each finger link's origin plus
        :data:`FINGERTIP_DEPTH` along the hand's approach axis (the pads' lower edge)."""
        out = {}
        for name, j in zip(("left_fingertip", "right_fingertip"), FINGER_JOINTS):
            s = self.bc.getLinkState(self.body, j, computeForwardKinematics=True)
            R = np.asarray(p.getMatrixFromQuaternion(s[5])).reshape(3, 3)
            out[name] = np.asarray(s[4]) + R[:, 2] * FINGERTIP_DEPTH
        return out

    def touching(self, body: int) -> bool:
        """Whether both fingers touch ``body``."""
        return all(len(self.bc.getContactPoints(self.body, body, linkIndexA=j)) > 0 for j in FINGER_JOINTS)

    def touches_any(self, body: int) -> bool:
        return len(self.bc.getContactPoints(self.body, body)) > 0
