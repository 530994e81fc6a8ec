"""The controller's side of the rollout loop: state layout, scene seed, stand-in, gripper schedule."""

import numpy as np
import pytest

from common.messages import RobotState
from common.gripper import gripper_schedule
from services.controller.rollout import EE, ROBOT_DIM, SimEnv, robot_features, stand_in_reference

pytestmark = pytest.mark.unit


class FakeSim:
    def __init__(self):
        self.resets, self.steps = [], []

    def reset(self, task, seed, variation):
        self.resets.append((task, seed, variation))
        return RobotState(t=0, joint_positions=np.arange(7.0), ee_position=np.array([0.1, 0.2, 0.3]), ee_yaw=0.5, gripper=0.04)

    def step(self, u):
        self.steps.append(u)
        return RobotState(t=len(self.steps), joint_positions=np.arange(7.0), ee_position=np.array([0.1, 0.2, 0.3]) + u[:3])


def test_robot_features_layout():
    x = robot_features(FakeSim().reset("push-straight", 0, {}))
    assert x.shape == (ROBOT_DIM,)
    assert np.array_equal(x[list(EE)], [0.1, 0.2, 0.3]) and x[10] == 0.5 and x[12] == 0.04


def test_every_reset_restores_the_runs_scene():
    sim = FakeSim()
    env = SimEnv(sim, "push-straight", scene_seed=7, variation={"clutter": 2})
    env.reset(123)
    env.reset(456)
    assert sim.resets == [("push-straight", 7, {"clutter": 2})] * 2
    x1 = env.step(np.array([0.01, 0.0, 0.0, 0.0]))
    assert x1[7] == pytest.approx(0.11)
    with pytest.raises(ValueError, match="unknown task"):
        SimEnv(sim, "juggle", 0)


def test_stand_in_reference_is_a_straight_line_from_the_start():
    x0 = np.zeros(ROBOT_DIM)
    x0[list(EE)] = [0.1, 0.0, 0.2]
    ref = stand_in_reference(x0, 30, (0.1, 0.0, 0.0))
    assert ref.shape == (30, 3)
    assert ref[-1] == pytest.approx([0.2, 0.0, 0.2]) and ref[0] == pytest.approx([0.1 + 0.1 / 30, 0.0, 0.2])


def test_gripper_schedule():
    o = gripper_schedule("open*12,closed*18", "stack")
    assert o.shape == (30, 4) and np.isnan(o[:, :3]).all()
    assert (o[:12, 3] == 1).all() and (o[12:, 3] == 0).all()
    assert gripper_schedule("", "stack") is None
    with pytest.raises(ValueError, match="covers 20 steps"):
        gripper_schedule("open*20", "stack")
    with pytest.raises(ValueError, match="no gripper action"):
        gripper_schedule("open*30", "push-straight")
    with pytest.raises(ValueError, match="expected open"):
        gripper_schedule("ajar*30", "stack")


def test_rollouts_keep_the_applied_action_beside_the_command():
    """The simulator clamps; each rollout keeps what it applied (RobotState.applied) beside the command."""
    from services.controller.node import rollout
    from services.controller.policy import LinearGaussianPolicy

    class ClampingSim(FakeSim):
        def step(self, u):
            msg = super().step(u)
            msg.applied = np.clip(u, -0.03, 0.03)
            msg.clamped = bool(np.any(msg.applied != u))
            return msg

    env = SimEnv(ClampingSim(), "push-straight", scene_seed=0)
    T = 3
    k = np.tile([0.1, 0.0, -0.01, 0.5], (T, 1))
    policy = LinearGaussianPolicy.from_cov(np.zeros((T, 4, ROBOT_DIM)), k, np.tile(np.eye(4) * 1e-12, (T, 1, 1)))
    _, U, A = rollout(env, policy, 0, np.zeros((T, 4)))
    assert np.allclose(U, [[0.1, 0.0, -0.01, 0.5]] * T)  # the command
    assert np.allclose(A, [[0.03, 0.0, -0.01, 0.03]] * T)  # what the simulator applied
