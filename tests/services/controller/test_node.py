import numpy as np
import pytest

from services.controller.config import ControllerConfig
from services.controller.node import RolloutEnv, imitate
from services.controller.plot import plot_cost_curve
from services.controller.node import ControllerNode, collect_rollouts, initial_policy, run_iteration
from services.controller.policy import LinearGaussianPolicy
from services.controller.toy import PaddedEnv, PointMassEnv, reach_cost


def _cfg(**kw):
    base = dict(rollouts=6, episode_length=10, init_var=(0.5, 0.5), iterations=2, seed=0)
    base.update(kw)
    return ControllerConfig(**base)


@pytest.mark.unit
def test_toy_envs_are_rollout_envs():
    assert isinstance(PointMassEnv(), RolloutEnv)
    env = PaddedEnv(PointMassEnv(2), 30)
    assert env.reset(0).shape == (30,)
    assert env.step(np.zeros(2)).shape == (30,)
    with pytest.raises(ValueError, match="below"):
        PaddedEnv(PointMassEnv(2), 3)


@pytest.mark.unit
def test_friction_is_nonlinear():
    env = PointMassEnv(1, process_noise=0.0, start_noise=0.0)
    dv = []
    for f in (0.5, 1.0, 2.0, 4.0):
        env.reset(0)
        dv.append(env.step(np.array([f]))[1])
    dv = np.array(dv)
    # Not proportional to the force: small forces barely move it against Coulomb friction.
    assert dv[0] / 0.5 < 0.75 * dv[3] / 4.0  # measured ratio ~0.6


@pytest.mark.unit
def test_parallel_rollouts_match_serial():
    cfg = _cfg()
    pol = initial_policy(cfg, np.zeros(4))
    a = collect_rollouts([PointMassEnv(2)], pol, 6, np.random.default_rng(1))
    b = collect_rollouts([PointMassEnv(2) for _ in range(3)], pol, 6, np.random.default_rng(1))
    c = collect_rollouts(lambda: PointMassEnv(2), pol, 6, np.random.default_rng(1), max_workers=4)
    np.testing.assert_array_equal(a.X, b.X)
    np.testing.assert_array_equal(a.U, c.U)
    assert a.X.shape == (6, 10, 4) and a.noise.shape == (6, 10, 2)


@pytest.mark.unit
def test_rollout_actions_follow_the_policy_and_the_override():
    cfg = _cfg()
    ov = np.full((10, 2), np.nan)
    ov[:, 1] = np.r_[np.ones(5), np.zeros(5)]  # e.g. a gripper open/close schedule
    pol = initial_policy(cfg, np.zeros(4), ov)
    s = collect_rollouts([PointMassEnv(2)], pol, 4, np.random.default_rng(0), action_override=ov)
    np.testing.assert_array_equal(s.U[:, :, 1], np.broadcast_to(ov[:, 1], (4, 10)))
    want = np.einsum("tux,ntx->ntu", pol.K, s.X) + pol.k + np.einsum("tij,ntj->nti", pol.chol, s.noise)
    np.testing.assert_allclose(s.U[:, :, 0], want[:, :, 0])
    with pytest.raises(ValueError, match="action_override"):
        collect_rollouts([PointMassEnv(2)], pol, 2, np.random.default_rng(0), action_override=ov[:5])


@pytest.mark.unit
def test_a_warm_start_sets_the_initial_mean_where_given_and_the_override_still_wins():
    cfg = _cfg()
    warm = np.full((10, 2), np.nan)
    warm[:, 0] = np.linspace(0.0, 0.1, 10)
    pol = initial_policy(cfg, np.zeros(4), initial_actions=warm)
    np.testing.assert_allclose(pol.k[:, 0], warm[:, 0])
    np.testing.assert_array_equal(pol.k[:, 1], initial_policy(cfg, np.zeros(4)).k[:, 1])
    np.testing.assert_array_equal(pol.cov, initial_policy(cfg, np.zeros(4)).cov)  # exploration as before
    ov = np.full((10, 2), np.nan)
    ov[:, 0] = 0.5
    np.testing.assert_allclose(initial_policy(cfg, np.zeros(4), ov, warm).k[:, 0], 0.5)
    with pytest.raises(ValueError, match="shape"):
        initial_policy(cfg, np.zeros(4), initial_actions=warm[:5])


@pytest.mark.unit
def test_run_iteration_costs_rollouts():
    cfg = _cfg()
    cost = reach_cost(2, 10, np.array([1.0, 0.0]))
    pol = initial_policy(cfg, np.zeros(4))
    s = run_iteration([PointMassEnv(2)], pol, cost, np.random.default_rng(0), n_rollouts=3)
    np.testing.assert_allclose(s.costs[1], cost.eval(s.X[1], s.U[1]).l)


@pytest.mark.unit
def test_env_errors_are_reported():
    class Broken:
        def reset(self, seed):
            return np.zeros(4)

        def step(self, u):
            return np.full(4, np.nan)

    cfg = _cfg()
    with pytest.raises(ValueError, match="bad state at step 1"):
        collect_rollouts([Broken()], initial_policy(cfg, np.zeros(4)), 2, np.random.default_rng(0))


@pytest.mark.unit
def test_stack_task_keeps_the_gripper_on_its_schedule():
    # Stack tasks: zero init variance on the gripper, which follows a schedule.
    cfg = ControllerConfig.for_task("stack", episode_length=10, rollouts=6, iterations=2)
    assert cfg.init_var[3] == 0.0

    class FourD(PointMassEnv):
        def __init__(self):
            super().__init__(dim=4)

    ov = np.full((10, 4), np.nan)
    ov[:, 3] = np.r_[np.ones(4), np.zeros(6)]
    cost = reach_cost(4, 10, np.array([0.05, 0.0, 0.0, 0.0]))
    res = imitate(cfg, [FourD(), FourD()], cost, progress=False, action_override=ov)
    np.testing.assert_array_equal(res.U[:, :, 3], np.broadcast_to(ov[:, 3], (6, 10)))
    np.testing.assert_allclose(res.policy.k[:, 3], ov[:, 3])
    np.testing.assert_allclose(res.policy.K[:, 3], 0)


@pytest.mark.unit
@pytest.mark.slow
def test_imitate_result_and_plot(tmp_path):
    cfg = _cfg(iterations=3)
    cost = reach_cost(2, 10, np.array([0.5, 0.0]))
    res = imitate(cfg, [PointMassEnv(2)], cost, progress=True)
    assert res.costs.shape == (4,)
    assert res.X.shape == (6, 10, 4) and res.U.shape == (6, 10, 2)
    assert isinstance(res.policy, LinearGaussianPolicy) and len(res.info) == 3
    png = plot_cost_curve(res.costs, tmp_path / "out" / "cost.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    plot_cost_curve({"a": res.costs, "b": res.costs * 2}, tmp_path / "two.png")
    assert (tmp_path / "two.png").stat().st_size > 1000


@pytest.mark.unit
def test_node_rejects_mismatched_policy():
    cfg = _cfg()
    pol = initial_policy(_cfg(episode_length=5), np.zeros(4))
    with pytest.raises(ValueError, match="does not match config"):
        ControllerNode(cfg, [PointMassEnv(2)], reach_cost(2, 10, np.zeros(2)), policy=pol)
