"""End to end on the nonlinear toy: the three update rules lower the cost from a poor start."""

import numpy as np
import pytest

from services.controller.config import ControllerConfig
from services.controller.node import imitate
from services.controller.node import ControllerNode
from services.controller.toy import PointMassEnv, reach_cost

pytestmark = [pytest.mark.unit, pytest.mark.slow]

T = 30


def _run(alg, iters, seed=0):
    cfg = ControllerConfig(algorithm=alg, rollouts=8, episode_length=T, init_var=(1.0, 1.0), seed=seed)
    cost = reach_cost(2, T, np.array([1.0, 0.5]))
    return imitate(cfg, [PointMassEnv(2, coulomb=1.0, max_force=2.0)], cost, n_iterations=iters, progress=False)


@pytest.mark.parametrize("seed", [0, 1])
def test_pilqr_lowers_the_cost_on_the_nonlinear_toy(seed):
    res = _run("pilqr", 8, seed)
    c = res.costs
    assert c[0] > 100  # the zero-mean initial policy does not move towards the goal
    assert c[-1] < 0.05 * c[0]
    assert np.all(c[3:] < c[0])
    assert np.min(c[:4]) > c[-1]  # still improving after the first few updates
    # The final policy actually brings the mass to the goal.
    np.testing.assert_allclose(res.X[:, -1, :2].mean(0), [1.0, 0.5], atol=0.05)
    assert all(np.isfinite(i.residual_ratio) for i in res.info[1:])


def test_lqr_and_pi2_also_improve_pi2_slowest():
    lqr, pi2 = _run("lqr", 6), _run("pi2", 6)
    assert lqr.costs[-1] < 0.1 * lqr.costs[0]
    # PI2 alone: 136 -> 83 over 6 updates on this seed; every update improves.
    assert pi2.costs[-1] < 0.7 * pi2.costs[0]
    assert np.all(np.diff(pi2.costs) < 0)
    assert pi2.costs[-1] > 5 * lqr.costs[-1]


def test_pilqr_lqr_step_respects_its_per_step_kl_bounds():
    cfg = ControllerConfig(algorithm="pilqr", rollouts=8, episode_length=T, init_var=(1.0, 1.0), seed=0)
    cost = reach_cost(2, T, np.array([1.0, 0.5]))
    node = ControllerNode(cfg, [PointMassEnv(2, coulomb=1.0, max_force=2.0)], cost)
    import services.controller.optimizer as opt

    seen = []
    orig = opt.lqr_update

    def spy(*a, **k):
        r = orig(*a, **k)
        seen.append((r, np.asarray(a[3])))
        return r

    opt.lqr_update = spy
    try:
        for _ in range(4):
            node.step()
    finally:
        opt.lqr_update = orig
    assert len(seen) == 4
    for r, bound in seen:
        assert r.converged
        assert np.all(r.kl <= (1 + cfg.kl_tolerance) * bound)
    # The bound handed to the LQR step is the base schedule times the current multiplier.
    assert np.ptp(seen[0][1] / cfg.kl_bounds()) < 1e-12


def test_exploration_never_collapses_below_the_variance_floor():
    """Every updated policy keeps each action variance at or above ``min_variance``: a KL-bounded LQR
    step on a steep cost shrank push-direction-change's to 1e-19 and PI2 then stopped the run."""
    cfg = ControllerConfig(algorithm="pilqr", rollouts=8, episode_length=T, init_var=(1.0, 1.0), seed=0,
                           min_variance=0.05)  # far above where this toy's policy converges
    cost = reach_cost(2, T, np.array([1.0, 0.5]))
    node = ControllerNode(cfg, [PointMassEnv(2, coulomb=1.0, max_force=2.0)], cost)
    lows = []
    for _ in range(5):
        node.step()
        lows.append(float(np.linalg.eigvalsh(node.policy.cov).min()))
    assert min(lows) >= 0.05 * (1 - 1e-9), lows
    assert min(lows) < 0.06  # the floor is what holds it: without it the variances fall below
