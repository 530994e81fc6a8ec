"""Robot control: limits are enforced by the simulator, bad actions rejected, reference push works."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.tasks import TASKS
from services.sim import demos
from services.sim.node import WORKSPACE_LO, SimNode

pytestmark = [pytest.mark.unit, pytest.mark.slow]


def test_reset_state_shapes(node: SimNode) -> None:
    s = node.reset("push-straight", 0)
    assert s.t == 0 and s.joint_positions.shape == (7,) and s.ee_position.shape == (3,)
    assert s.ee_quaternion.shape == (4,) and not s.clamped
    assert s.ee_yaw == pytest.approx(math.pi / 2, abs=0.02)
    assert s.gripper > 0.07  # push-straight: gripper open


def test_translation_and_rotation_are_clamped(node: SimNode) -> None:
    s0 = node.reset("push-straight", 0)
    s1 = node.step(np.array([1.0, -1.0, 0.5, 3.0]))
    lim = TASKS["push-straight"].max_translation
    d = s1.ee_position - s0.ee_position
    assert s1.clamped
    assert np.all(np.abs(d) <= lim + 0.003), d
    assert abs(d[0]) > lim - 0.005 and abs(d[1]) > lim - 0.005
    dyaw = (s1.ee_yaw - s0.ee_yaw + math.pi) % (2 * math.pi) - math.pi
    assert dyaw == pytest.approx(TASKS["push-straight"].max_rotation, abs=0.02)
    s2 = node.step(np.array([0.01, 0.0, 0.0, 0.0]))
    assert not s2.clamped
    assert s2.ee_position[0] - s1.ee_position[0] == pytest.approx(0.01, abs=0.003)


def test_workspace_floor_is_enforced(node: SimNode) -> None:
    node.reset("push-straight", 0)
    for _ in range(8):
        s = node.step(np.array([0.0, 0.0, -0.03, 0.0]))
    assert s.clamped
    assert s.ee_position[2] >= WORKSPACE_LO[2] - 0.003


@pytest.mark.parametrize("bad", [[np.nan, 0, 0, 0], [0, 0, np.inf, 0], [0, 0, 0, -np.inf]])
def test_non_finite_actions_raise(node: SimNode, bad) -> None:
    node.reset("push-straight", 0)
    with pytest.raises(ValueError, match="non-finite"):
        node.step(np.array(bad, dtype=float))
    assert node.t == 0  # nothing happened


@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros(5), np.zeros((2, 2)), "abcd", None])
def test_wrong_shape_raises(node: SimNode, bad) -> None:
    node.reset("push-straight", 0)
    with pytest.raises(ValueError, match="action"):
        node.step(bad)


def test_gripper_command_clamped_and_applied(node: SimNode) -> None:
    node.reset("stack", 0)
    s = node.step(np.array([0.0, 0.0, 0.0, 2.0]))
    assert s.clamped and s.gripper > 0.075
    s = node.step(np.array([0.0, 0.0, 0.0, 0.0]))
    assert not s.clamped and s.gripper < 0.005


def test_grasped_push_keeps_gripper_closed(node: SimNode) -> None:
    s = node.reset("push-straight-grasped", 0)
    assert s.gripper < 0.005
    s = node.step(np.array([0.0, 0.0, 0.0, 0.0]))
    assert s.gripper < 0.005


def test_stack_simple_starts_grasped(node: SimNode) -> None:
    node.reset("stack-simple", 0)
    for _ in range(3):
        node.step(np.array([0.0, 0.0, 0.03, 0.0]))
    gt = node.ground_truth()
    block_z = gt["objects"]["yellow_octagon"][2]
    assert block_z > 0.1  # lifted with the hand: a friction grasp holds it
    assert gt["ee"][2] - block_z == pytest.approx(0.0, abs=0.01)


def test_pour_tilt_rotates_the_can(node: SimNode) -> None:
    node.reset("pour", 0)
    for _ in range(6):
        s = node.step(np.array([0.0, 0.0, 0.01, 0.25]))
    assert s.ee_tilt == pytest.approx(1.5, abs=0.05)
    q = node.ground_truth()["objects"]["can"][3:]
    import pybullet as p

    axis = np.asarray(p.getMatrixFromQuaternion(q)).reshape(3, 3)[:, 2]
    assert axis[1] < -0.9  # the can's top now points to -y, where the mug stands


def test_rig_and_episode_guards() -> None:
    # bookkeeping, not physics: a node with 8 sub-steps a step plays the pour episode to its end
    from services.sim.config import SimConfig

    with SimNode(SimConfig(substeps=8)) as node:
        _guards(node)


def _guards(node: SimNode) -> None:
    node.reset("push-straight", 0, rig="demo")
    with pytest.raises(RuntimeError, match="demo_step"):
        node.step(np.zeros(4))
    node.reset("pour", 0)
    for _ in range(TASKS["pour"].episode_length):
        node.step(np.zeros(4))
    assert node.done
    with pytest.raises(RuntimeError, match="episode is over"):
        node.step(np.zeros(4))
    with pytest.raises(RuntimeError, match="step\\(action\\)"):
        node.demo_step()


def test_unknown_task_and_rig_are_named(node: SimNode) -> None:
    with pytest.raises(ValueError, match="push-straight.*pour"):
        node.reset("juggle", 0)
    with pytest.raises(ValueError, match="rig"):
        node.reset("stack", 0, rig="both")
    with pytest.raises(ValueError, match="seed"):
        node.reset("stack", -1)


@pytest.mark.parametrize("seed", [0, 3, 7])
def test_scripted_robot_push_succeeds(node: SimNode, seed: int) -> None:
    s = node.reset("push-straight", seed)
    st = TASKS["push-straight"]
    for _ in range(st.episode_length):
        gt = node.ground_truth()
        a = demos.robot_push_action(s.ee_position, s.ee_yaw, gt["objects"]["yellow_octagon"][:3], gt["goal"],
                                    0.025, st.max_translation, st.max_rotation)
        s = node.step(a)
    assert node.success()


def test_yaw_step_across_pi_turns_the_short_way(node: SimNode) -> None:
    """+0.25 rad from 3.07 rad wraps to -2.96 rad: the wrist turns 0.25 rad, not ~6 (it swept 5.1 before)."""
    node.reset("push-straight", 0)
    for _ in range(6):
        s = node.step(np.array([0.0, 0.0, 0.0, 0.25]))
    assert s.ee_yaw == pytest.approx(3.07, abs=0.03)
    wrist = []
    step = node.bc.stepSimulation

    def recording_step():
        step()
        wrist.append(node.scene.robot.joint_positions()[6])

    node.bc.stepSimulation = recording_step
    try:
        s = node.step(np.array([0.0, 0.0, 0.0, 0.25]))
    finally:
        node.bc.stepSimulation = step
    travel = float(np.sum(np.abs(np.diff(wrist))))
    assert travel < 0.4, f"the wrist joint travelled {travel:.2f} rad for a 0.25 rad step"
    assert s.ee_yaw == pytest.approx(3.32 - 2 * math.pi, abs=0.03)
    assert s.applied[3] == pytest.approx(0.25) and s.clamps == ()


def test_every_clamp_is_reported_with_the_applied_action(node: SimNode) -> None:
    node.reset("push-straight", 0)
    # 3 cm on each axis is within the per-axis limit, but 5.2 cm ahead of the end effector:
    # the hidden lag limit (MAX_LAG) shortens it, and says so.
    s = node.step(np.array([-0.03, -0.03, 0.03, 0.0]))
    assert s.clamped and s.clamps == ("lag",)
    assert np.linalg.norm(s.applied[:3]) < 0.051 and not np.allclose(np.abs(s.applied[:3]), 0.03)
    node.reset("push-straight", 0)
    s = node.step(np.array([0.01, 0.0, 0.0, 0.0]))
    assert not s.clamped and s.clamps == () and np.allclose(s.applied, [0.01, 0.0, 0.0, 0.0], atol=1e-9)
    s = node.step(np.array([0.5, 0.0, 0.0, 1.0]))
    assert set(s.clamps) == {"translation", "rotation"}
    assert s.applied[0] == pytest.approx(0.03, abs=1e-9) and s.applied[3] == pytest.approx(0.25)
    node.reset("pour", 0)
    for _ in range(10):
        s = node.step(np.array([0.0, 0.0, 0.0, 0.25]))
    assert "tilt" in s.clamps and s.applied[3] < 0.25  # stopped at the tilt range
    node.reset("stack", 0)
    s = node.step(np.array([0.0, 0.0, 0.0, 1.5]))
    assert s.clamps == ("gripper",) and s.applied[3] == 1.0
