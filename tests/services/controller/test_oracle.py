"""The graph cost and the controller together with ground-truth perception (the named oracle),
in one process: a successful push costs least, the harness runs end to end."""

import json
from dataclasses import asdict, replace

import numpy as np
import pytest

from common.graph import cloning
from common.graph.config import GraphConfig
from common.graph.cost import GraphCost
from common.tasks import get_task
from services.controller import oracle as oi
from services.controller.config import ImitationSettings
from services.sim.api import SimNode
from tools.scripted import PUSH_VARIANTS, scripted_push

GRAPH = GraphConfig(motion_threshold=oi.PUSH_MOTION_THRESHOLD)


@pytest.fixture(scope="module")
def pushes():
    """One push demonstration (demo seed 7); scripted robot pushes on scene seeds 0 and 1."""
    with SimNode() as node:
        demo = oi.record_demo(node, oi.OracleRun(graph=GRAPH))
        cost = GraphCost(demo.layout, demo.plan, get_task("push-straight").edge_weights, GRAPH)
        out = {}
        harness = oi.OracleRun().graph  # the harness's graph: registered demonstration, no wrist edge
        for seed in (0, 1):
            env = oi.OracleGraphEnv(node, demo, seed)
            for v in PUSH_VARIANTS:
                X, U, o = scripted_push(env, v)
                out[seed, v] = (float(cost.eval(X, U).l.sum()), o)
            unturned = replace(demo, layout=replace(demo.layout, wrist_edge=False))
            reg, _ = unturned.registered(oi.groundtruth_start(node, unturned, seed)[0], "groundtruth")
            rcost = GraphCost(reg.layout, reg.plan, get_task("push-straight").edge_weights, harness)
            env = oi.OracleGraphEnv(node, reg, seed)
            for v in PUSH_VARIANTS:
                X, U, o = scripted_push(env, v)
                out["registered", seed, v] = (float(rcost.eval(X, U).l.sum()), o)
    return demo, out


@pytest.mark.unit
@pytest.mark.slow
def test_the_robot_gripper_is_cloned_closed_from_the_pinching_demonstrator(pushes):
    demo, _ = pushes
    assert demo.gripper == "closed" and demo.apertures.max() < cloning.GRIP_THRESHOLD
    assert abs(demo.yaw) < 0.3  # finger axis across the push (+x), as thumb -> index
    assert demo.layout.anchors == ("yellow_octagon",)
    assert cloning.clone_gripper(np.full(5, 0.08), np.ones((5, 1), bool)) == "open"


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_a_successful_push_costs_less_than_failing_ones(pushes, seed):
    _, out = pushes
    ok, short, side = (out[seed, v] for v in PUSH_VARIANTS)
    assert ok[1]["success"] and not short[1]["success"] and not side[1]["success"]
    assert ok[0] < short[0] and ok[0] < side[0], (ok[0], short[0], side[0])
    # the same with the harness's graph: registered to the robot scene, no wrist edge
    ok, short, side = (out["registered", seed, v] for v in PUSH_VARIANTS)
    assert ok[1]["success"] and not short[1]["success"] and not side[1]["success"]
    assert ok[0] < short[0] and ok[0] < side[0], (ok[0], short[0], side[0])


@pytest.mark.unit
@pytest.mark.slow
def test_the_harness_runs_one_iteration_and_writes_its_outputs(tmp_path):
    s = oi.run(oi.OracleRun(seed=0, loop=ImitationSettings(iterations=1, rollouts=2)), tmp_path, log=None)
    assert s["perception"] == "groundtruth" and s["task"] == "push-straight" and s["iterations"] == 1
    assert isinstance(s["success"], bool) and np.isfinite(s["final_cost"]) and s["gripper"] == "closed"
    assert {"demo", "rollouts", "update", "evaluate", "final", "sim", "graph_state"} <= set(s["stage_s"])
    saved = json.loads((tmp_path / "summary.json").read_text())
    for k in ("task", "success", "iterations", "final_cost", "wall_s", "perception", "stage_s", "noisy_success_share"):
        assert k in saved
    assert (tmp_path / "cost.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "cost_steps.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # Figure 3: cost per time step
    for row in saved["history"]:
        assert len(row["step_costs"]) == 30 and np.isclose(sum(row["step_costs"]), row["mean_execution_cost"], rtol=1e-4)
    assert len(saved["history"]) == 2 and saved["kept_iteration"] in (0, 1)
    assert saved["align"] and saved["settings"] == asdict(ImitationSettings(iterations=1, rollouts=2))  # every setting the loop used
    from services.controller.policy import LinearGaussianPolicy

    pol = LinearGaussianPolicy.load(tmp_path / "policy.npz")  # the yaw acts as cloned, not learned
    assert np.abs(pol.K[:, 3]).max() == 0.0 and np.abs(pol.k[:, 3]).max() < 0.02 and pol.cov[:, 3, 3].max() <= 1e-6


@pytest.mark.unit
def test_oracle_run_rejects_bad_settings():
    with pytest.raises(ValueError, match="pour"):
        oi.OracleRun(task="pour")
    with pytest.raises(ValueError, match="gripper"):
        oi.OracleRun(gripper="half")
    with pytest.raises(ValueError, match="select"):
        ImitationSettings(select="success")


@pytest.mark.unit
@pytest.mark.slow
def test_final_object_error_measures_the_final_arrangement_against_the_demonstration(pushes):
    demo, _ = pushes
    lay, p = demo.layout, demo.plan
    x = np.zeros(lay.start + lay.dim)
    (ring_block,) = [b for b in lay.vector_blocks() if b.kind == "object"]
    x[lay.slices[ring_block]] = p.objects[-1, 1] - p.objects[-1, 0]  # ring - block as the demo ends
    assert cloning.final_object_error(demo.layout, demo.plan, x) == pytest.approx(0.0, abs=1e-12)
    x[lay.slices[ring_block]] += [0.0, 0.01, 0.0]
    assert cloning.final_object_error(demo.layout, demo.plan, x) == pytest.approx(0.01)
    x[lay.start + 3:] = 5.0  # hand blocks take no part
    assert cloning.final_object_error(demo.layout, demo.plan, x) == pytest.approx(0.01)


@pytest.mark.unit
@pytest.mark.slow
def test_registration_turns_the_demonstration_onto_the_robot_scene(pushes):
    demo, _ = pushes
    p = demo.plan
    b0, r0 = p.objects[0, 0], p.objects[0, 1]
    a = np.radians(12.0)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    robot = {p.names[0]: b0 + [0.01, 0.02, 0], p.names[1]: b0 + [0.01, 0.02, 0] + R @ (r0 - b0)}
    turned, ang = demo.registered(robot, "groundtruth")
    assert ang == pytest.approx(a)
    q = turned.plan
    np.testing.assert_allclose(q.objects[0, 1] - q.objects[0, 0], R @ (r0 - b0), atol=1e-12)
    # distances within the demonstration (hand to block, over time) are unchanged
    np.testing.assert_allclose(np.linalg.norm(q.hand - q.objects[:, :1], axis=2),
                               np.linalg.norm(p.hand - p.objects[:, :1], axis=2), atol=1e-12)
    np.testing.assert_array_equal(q.anchors, p.anchors)
    assert turned.yaw == pytest.approx(demo.yaw + a)


@pytest.mark.unit
@pytest.mark.slow
def test_yaw_steps_are_cloned_from_the_pinch_axis_turn(pushes):
    demo, _ = pushes
    T = 30
    a = np.linspace(0.0, 0.6, T)  # the thumb -> index axis turns 0.6 rad over the episode
    hand = np.zeros((T, 3, 3))
    hand[:, 1, 0], hand[:, 1, 1] = np.cos(a), np.sin(a)
    steps = cloning.clone_yaw_steps(hand)
    assert steps.shape == (T,) and steps[-1] == 0.0
    np.testing.assert_allclose(steps[:-1], np.diff(a), atol=1e-12)
    hand[15:, 1] *= -1  # thumb and index swap sides: the same axis for a parallel gripper
    np.testing.assert_allclose(cloning.clone_yaw_steps(hand)[:-1], np.diff(a), atol=1e-12)
    # the simulated push-straight demonstrator does not turn its hand
    yaw_steps = cloning.clone_yaw_steps(demo.plan.hand)
    assert np.abs(yaw_steps).max() < 0.02 and yaw_steps.shape == (T,)
    with pytest.raises(ValueError, match="yaw"):
        ImitationSettings(yaw="spin")
    with pytest.raises(ValueError, match="init_var_scale"):
        ImitationSettings(init_var_scale=0.0)


@pytest.mark.unit
def test_exploration_stays_inside_the_action_clamp():
    """The harness explores with std limit / 3 per translation axis (~0.3 % of first-iteration
    actions clamped), below common.tasks' limit / 2 cap."""
    t = get_task("push-straight")
    var = np.array(t.exploration_var()) * oi.OracleRun().loop.init_var_scale
    assert np.sqrt(var[:3]).max() == pytest.approx(t.max_translation / 3)
    assert np.sqrt(var[3]) <= t.max_rotation / 3 + 1e-12


@pytest.mark.unit
@pytest.mark.slow
def test_the_harness_stacks_with_the_demonstrations_gripper_on_the_retimed_clock(tmp_path):
    """stack in the harness: the gripper schedule is cloned from the demonstration's ground-truth
    apertures on the plan's retimed axis (the arm starts ~18 cm from the block: the close comes
    later than on the demonstration's clock), and the policy executes it as an override."""
    from common.gripper import demo_gripper_schedule, demo_states
    from services.sim import api as sim_api

    cfg = oi.OracleRun(task="stack", seed=101, demo_seed=101, loop=ImitationSettings.for_task("stack"))
    with sim_api.SimNode() as sim:
        raw = oi.record_demo(sim, cfg)
        demo, _ = oi.onto_robot(sim, raw, 101)
    assert raw.gripper == "task" and demo.timing["changed"] and demo.timing["reach_steps"] > 0
    override = oi.gripper_override(demo, raw.apertures)
    uniform = demo_gripper_schedule(demo_states(raw.apertures)[0], "stack")[1]
    assert np.argmin(override[:, 3]) > np.argmin(uniform[:, 3])  # closes later: the arm is still on its way
    s = oi.run(replace(cfg, loop=ImitationSettings(iterations=1, rollouts=2)), tmp_path, log=None)
    assert s["task"] == "stack" and s["block_error_m"] is None and np.isfinite(s["final_object_error_m"])
    assert s["retiming"]["changed"]
    from services.controller.policy import LinearGaussianPolicy

    pol = LinearGaussianPolicy.load(tmp_path / "policy.npz")
    np.testing.assert_array_equal(pol.k[:, 3], override[:, 3])  # the schedule, not learned


@pytest.mark.unit
@pytest.mark.slow
def test_stack_started_along_the_hands_path_stacks_before_any_update_and_counts_as_first_success_0(tmp_path):
    """stack's defaults (path hand; each gripper change once the gripper is there): the initial policy's mean
    execution, on the seed of Table 1's first run, picks the octagon up and sets it on the ring (named oracle:
    the harness's ground-truth graph); a success at iteration 0 is the first success, 0."""
    loop = replace(ImitationSettings.for_task("stack"), iterations=1, rollouts=2)
    s = oi.run(oi.OracleRun(task="stack", seed=301, demo_seed=301, loop=loop), tmp_path, log=None)
    assert s["history"][0]["success"], s["history"][0]["failed"]
    assert s["first_success_iteration"] == 0 and s["settings"]["path"] == "hand"
