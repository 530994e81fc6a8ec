import os

import numpy as np
import pybullet as p
import pybullet_data
import pytest
from pybullet_utils import bullet_client

from common.graph.kinematics import gripper_nodes
from services.sim.robot import EE_LINK, FINGER_JOINTS


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("opening", [0.0, 0.03, 0.08])
def test_fingertips_from_the_end_effector_pose_match_the_panda_model(opening):
    bc = bullet_client.BulletClient(connection_mode=p.DIRECT)
    try:
        body = bc.loadURDF(os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf"), useFixedBase=True)
        for j, v in zip(range(7), (0.3, -0.5, 0.2, -2.0, 0.4, 1.8, 0.1)):
            bc.resetJointState(body, j, v)
        for j in FINGER_JOINTS:
            bc.resetJointState(body, j, opening / 2)
        ee = bc.getLinkState(body, EE_LINK, computeForwardKinematics=True)
        nodes = gripper_nodes(np.asarray(ee[4]), np.asarray(ee[5]), opening)
        R = np.asarray(p.getMatrixFromQuaternion(ee[5])).reshape(3, 3)
        for name, j in zip(("left_tip", "right_tip"), FINGER_JOINTS):
            f = np.asarray(bc.getLinkState(body, j, computeForwardKinematics=True)[4])
            # the finger frame sits higher up the finger; across the jaw (hand y) it is the pad
            assert (f - ee[4]) @ R[:, 1] == pytest.approx((nodes[name] - ee[4]) @ R[:, 1], abs=1e-6)
            assert np.linalg.norm((f - nodes[name]) - ((f - nodes[name]) @ R[:, 2]) * R[:, 2]) < 1e-6
        assert np.linalg.norm(nodes["left_tip"] - nodes["right_tip"]) == pytest.approx(opening)
        np.testing.assert_allclose(nodes["centre"], ee[4])
    finally:
        bc.disconnect()


@pytest.mark.unit
def test_bad_robot_state_is_refused():
    with pytest.raises(ValueError, match="opening"):
        gripper_nodes(np.zeros(3), np.array([0, 0, 0, 1.0]), -0.01)
    closed = gripper_nodes(np.zeros(3), np.array([0, 0, 0, 1.0]), -2e-9)  # pybullet's closed fingers
    np.testing.assert_array_equal(closed["left_tip"], closed["right_tip"])
    # seen: fingers closed on each other on push-straight-grasped read -1.1 mm and crashed the oracle harness
    pressed = gripper_nodes(np.zeros(3), np.array([0, 0, 0, 1.0]), -0.0011452835766880554)
    np.testing.assert_array_equal(pressed["left_tip"], pressed["right_tip"])
    with pytest.raises(ValueError, match="unit length"):
        gripper_nodes(np.zeros(3), np.array([0, 0, 0, 2.0]), 0.02)
    with pytest.raises(ValueError, match="finite"):
        gripper_nodes(np.array([np.nan, 0, 0]), np.array([0, 0, 0, 1.0]), 0.02)
