"""The robot's gripper and yaw at reset as a scene variation (robot_gripper, robot_yaw)."""

import math

import pytest

from services.sim.config import SceneConfig
from services.sim.node import SimNode


@pytest.mark.unit
@pytest.mark.slow
def test_push_with_closed_fingers_and_a_given_yaw_keeps_them_through_the_episode():
    with SimNode() as node:
        s = node.reset("push-straight", 0)
        assert s.gripper > 0.075 and abs(s.ee_yaw - math.pi / 2) < 0.01  # the task's: open, yaw pi/2
        s = node.reset("push-straight", 0, {"robot_gripper": "closed", "robot_yaw": 0.3})
        assert s.gripper < 0.002 and abs(s.ee_yaw - 0.3) < 0.01
        for _ in range(3):
            s = node.step([0.01, 0.0, -0.01, 0.0])
        assert s.gripper < 0.002 and abs(s.ee_yaw - 0.3) < 0.02
        with pytest.raises(ValueError, match="robot_gripper"):
            node.reset("stack-simple", 0, {"robot_gripper": "open"})  # starts holding the block
        with pytest.raises(ValueError, match="robot_yaw"):
            node.reset("pour", 0, {"robot_yaw": 0.1})  # hand on its side


@pytest.mark.unit
@pytest.mark.parametrize("bad", [{"robot_gripper": "half"}, {"robot_yaw": 4.0}, {"robot_yaw": float("nan")}])
def test_bad_robot_start_settings_name_the_field(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        SceneConfig.from_dict(bad)
