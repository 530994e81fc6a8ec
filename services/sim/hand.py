"""A human-like demonstrator hand that acts on the objects physically.

The hand is one pybullet multibody, skin-toned, with a blue sleeve stub so it is
visibly unlike the (white/grey) robot:

* base: the palm (a box) plus the sleeve (visual only);
* links 0 and 1: thumb and index finger, capsules hanging down from the palm's
  back and front edge, on prismatic joints along the palm's x axis, so they pinch
  towards each other (the grasp aperture is the thumb-index tip distance);
* links 2-4: middle, ring and little finger, curled capsules on fixed joints. They are
  visual only (no collision shape), so they never disturb a pinch.

The palm is dynamic (0.3 kg) and driven like a mocap body: a fixed constraint to the
world whose target pose is moved every physics sub-step, with a bounded force, so the
hand pushes objects by contact.

Grasping: thumb and index squeeze the object by friction, and a fixed grasp
constraint between palm and object is created **only when the aperture command is
closing and both the thumb and the index are in contact with that object**; it is
removed as soon as the command opens beyond the grasp width. (A pure friction grasp
with capsule fingers on a mocap palm slips when the hand accelerates; the
contact-gated constraint keeps the grasp physical in when it may start and end.)

Hand pose commands refer to the *grip point*: the point midway between the thumb and
index tips. Orientation is Rx(tilt) Rz(yaw) (tilt about the table's x axis, used for
pouring). Yaw 0 means the pinch closes along the table's x axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from services.sim.quiet import import_pybullet

p = import_pybullet()

SKIN = (0.93, 0.72, 0.58, 1.0)
SLEEVE = (0.15, 0.25, 0.55, 1.0)

PALM_HALF = (0.055, 0.045, 0.012)
PINCH_Y = -0.03  # y of the thumb/index line in the palm frame
FINGER_X = 0.045  # |x| of the thumb and index joints when fully open
TIP_DEPTH = 0.0835  # depth of the thumb and index tips below the palm centre
MAX_APERTURE = 2 * FINGER_X  # 9 cm between the tips (7.2 cm between the finger surfaces)
MIN_APERTURE = 0.02
GRIP_LOCAL = np.array([0.0, PINCH_Y, -TIP_DEPTH])

THUMB, INDEX, MIDDLE, RING, LITTLE = range(5)
# name, radius, cylinder length, joint origin (palm frame), curl about y (rad)
_FINGERS = (
    ("thumb", 0.0095, 0.062, (-FINGER_X, PINCH_Y, -PALM_HALF[2]), 0.0),
    ("index", 0.0085, 0.063, (FINGER_X, PINCH_Y, -PALM_HALF[2]), 0.0),
    ("middle", 0.0085, 0.045, (0.048, -0.01, -PALM_HALF[2]), 0.7),
    ("ring", 0.008, 0.04, (0.044, 0.01, -PALM_HALF[2]), 0.8),
    ("little", 0.007, 0.032, (0.036, 0.029, -PALM_HALF[2]), 0.9),
)
KEYPOINTS = ("wrist", "thumb_tip", "index_tip", "middle_tip", "ring_tip", "little_tip")


def hand_quaternion(yaw: float, tilt: float) -> np.ndarray:
    qz = p.getQuaternionFromEuler([0.0, 0.0, yaw])
    qx = p.getQuaternionFromEuler([tilt, 0.0, 0.0])
    return np.asarray(p.multiplyTransforms([0, 0, 0], qx, [0, 0, 0], qz)[1])


@dataclass(frozen=True)
class HandSnapshot:
    """What the demonstrator's hand looks like after a step (table frame)."""

    t: int
    keypoints: dict[str, np.ndarray]  # name -> (3,), see KEYPOINTS
    aperture: float  # thumb-index tip distance (m)
    grasping: str | None  # name of the object held by the grasp constraint, if any


class HandDemonstrator:
    """The hand multibody, its mocap constraint and its contact-gated grasp."""

    def __init__(self, bc, grip_pos, yaw: float = 0.0, tilt: float = 0.0,
                 aperture: float = MAX_APERTURE, max_force: float = 300.0) -> None:
        self.bc = bc
        self.max_force = max_force
        self.body = self._build()
        pos, quat = self._base_pose(np.asarray(grip_pos, float), yaw, tilt)
        bc.resetBasePositionAndOrientation(self.body, pos.tolist(), quat.tolist())
        q = self._finger_q(aperture)
        for j in (THUMB, INDEX):
            bc.resetJointState(self.body, j, q)
        self._cid = bc.createConstraint(self.body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], pos.tolist())
        self._grasp_cid: int | None = None
        self._grasp_name: str | None = None
        self._grasp_aperture = 0.0
        self.command(grip_pos, yaw, tilt, aperture)

    # --- construction -------------------------------------------------------------------
    def _build(self) -> int:
        bc = self.bc
        palm_col = bc.createCollisionShape(p.GEOM_BOX, halfExtents=PALM_HALF)
        sleeve_q = p.getQuaternionFromEuler([0.0, math.pi / 2, 0.0])
        palm_vis = bc.createVisualShapeArray(
            [p.GEOM_BOX, p.GEOM_CYLINDER], halfExtents=[PALM_HALF, [0, 0, 0]], radii=[0, 0.032],
            lengths=[0, 0.09], rgbaColors=[SKIN, SLEEVE],
            visualFramePositions=[[0, 0, 0], [-PALM_HALF[0] - 0.05, 0.0, 0.012]],
            visualFrameOrientations=[[0, 0, 0, 1], list(sleeve_q)])
        masses, cols, viss, poss, orns, types, axes = [], [], [], [], [], [], []
        for k, (_, r, length, origin, curl) in enumerate(_FINGERS):
            frame = [0.0, 0.0, -length / 2]
            vis = bc.createVisualShape(p.GEOM_CAPSULE, radius=r, length=length, rgbaColor=SKIN,
                                       visualFramePosition=frame)
            col = (bc.createCollisionShape(p.GEOM_CAPSULE, radius=r, height=length, collisionFramePosition=frame)
                   if k in (THUMB, INDEX) else -1)
            masses.append(0.03)
            cols.append(col)
            viss.append(vis)
            poss.append(list(origin))
            orns.append(list(p.getQuaternionFromEuler([0.0, curl, 0.0])))
            types.append(p.JOINT_PRISMATIC if k in (THUMB, INDEX) else p.JOINT_FIXED)
            axes.append([1.0, 0, 0] if k == THUMB else [-1.0, 0, 0] if k == INDEX else [0, 0, 1.0])
        body = bc.createMultiBody(
            0.3, palm_col, palm_vis, basePosition=[0, 0, 1], linkMasses=masses,
            linkCollisionShapeIndices=cols, linkVisualShapeIndices=viss, linkPositions=poss,
            linkOrientations=orns, linkInertialFramePositions=[[0, 0, 0]] * 5,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 5, linkParentIndices=[0] * 5,
            linkJointTypes=types, linkJointAxis=axes)
        for link in range(-1, 5):
            bc.changeDynamics(body, link, lateralFriction=1.2, spinningFriction=0.01, restitution=0.0,
                              linearDamping=0.0, angularDamping=0.0)
        for j in (THUMB, INDEX):
            bc.changeDynamics(body, j, jointLowerLimit=0.0, jointUpperLimit=(MAX_APERTURE - MIN_APERTURE) / 2)
        return body

    # --- commands -------------------------------------------------------------------------
    @staticmethod
    def _base_pose(grip: np.ndarray, yaw: float, tilt: float) -> tuple[np.ndarray, np.ndarray]:
        quat = hand_quaternion(yaw, tilt)
        R = np.asarray(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        return grip - R @ GRIP_LOCAL, quat

    @staticmethod
    def _finger_q(aperture: float) -> float:
        a = float(np.clip(aperture, MIN_APERTURE, MAX_APERTURE))
        return (MAX_APERTURE - a) / 2

    def teleport(self, grip_pos, yaw: float, tilt: float, aperture: float) -> None:
        """Put the hand at once (no physics step) at grip point ``grip_pos``, orientation and thumb-index opening."""
        pos, quat = self._base_pose(np.asarray(grip_pos, float), yaw, tilt)
        self.bc.resetBasePositionAndOrientation(self.body, pos.tolist(), quat.tolist())
        q = self._finger_q(aperture)
        for j in (THUMB, INDEX):
            self.bc.resetJointState(self.body, j, q)

    def command(self, grip_pos, yaw: float, tilt: float, aperture: float, squeeze: float = 15.0) -> None:
        """Move the palm's mocap target and the thumb/index motors (call every sub-step)."""
        pos, quat = self._base_pose(np.asarray(grip_pos, float), yaw, tilt)
        self.bc.changeConstraint(self._cid, pos.tolist(), jointChildFrameOrientation=quat.tolist(),
                                 maxForce=self.max_force)
        q = self._finger_q(aperture)
        self.bc.setJointMotorControlArray(self.body, [THUMB, INDEX], p.POSITION_CONTROL,
                                          targetPositions=[q, q], forces=[squeeze, squeeze],
                                          positionGains=[0.2, 0.2])
        self._aperture_cmd = float(aperture)

    def update_grasp(self, objects: dict[str, int]) -> None:
        """Create or release the grasp constraint (see the module docstring)."""
        if self._grasp_cid is not None:
            if self._aperture_cmd > self._grasp_aperture + 0.01:
                self.release()
            return
        if self._aperture_cmd >= self.aperture() - 0.005:  # not squeezing anything
            return
        for name, body in objects.items():
            if self._touches(body, THUMB) and self._touches(body, INDEX):
                self.grasp(name, body)
                return

    def grasp(self, name: str, body: int) -> None:
        """Fix ``body`` to the palm in its current relative pose."""
        hp, hq = self.bc.getBasePositionAndOrientation(self.body)
        op, oq = self.bc.getBasePositionAndOrientation(body)
        ip, iq = self.bc.invertTransform(hp, hq)
        rp, rq = self.bc.multiplyTransforms(ip, iq, op, oq)
        self._grasp_cid = self.bc.createConstraint(self.body, -1, body, -1, p.JOINT_FIXED, [0, 0, 0],
                                                   rp, [0, 0, 0], rq, [0, 0, 0, 1])
        self.bc.changeConstraint(self._grasp_cid, maxForce=60.0)
        self._grasp_name = name
        self._grasp_aperture = self.aperture()

    def release(self) -> None:
        if self._grasp_cid is not None:
            self.bc.removeConstraint(self._grasp_cid)
        self._grasp_cid, self._grasp_name = None, None

    def _touches(self, body: int, link: int) -> bool:
        return len(self.bc.getContactPoints(self.body, body, linkIndexA=link)) > 0

    # --- state ----------------------------------------------------------------------------
    @property
    def grasping(self) -> str | None:
        return self._grasp_name

    def keypoints(self) -> dict[str, np.ndarray]:
        """Wrist, thumb tip, index tip and the other finger tips (table frame, metres)."""
        bc = self.bc
        bp, bq = bc.getBasePositionAndOrientation(self.body)
        out = {"wrist": np.asarray(bc.multiplyTransforms(bp, bq, [-PALM_HALF[0], 0, 0], [0, 0, 0, 1])[0])}
        states = bc.getLinkStates(self.body, list(range(5)), computeForwardKinematics=True)
        for (name, r, length, _, _), s in zip(_FINGERS, states):
            tip = bc.multiplyTransforms(s[4], s[5], [0, 0, -(length + r)], [0, 0, 0, 1])[0]
            out[f"{name}_tip"] = np.asarray(tip)
        return out

    def aperture(self) -> float:
        """Grasp aperture: the distance between the thumb and index tips (m)."""
        states = self.bc.getLinkStates(self.body, [THUMB, INDEX], computeForwardKinematics=True)
        tips = [np.asarray(self.bc.multiplyTransforms(s[4], s[5], [0, 0, -(f[2] + f[1])], [0, 0, 0, 1])[0])
                for s, f in zip(states, _FINGERS[:2])]
        return float(np.linalg.norm(tips[0] - tips[1]))

    def state(self, t: int) -> HandSnapshot:
        return HandSnapshot(t, self.keypoints(), self.aperture(), self.grasping)
