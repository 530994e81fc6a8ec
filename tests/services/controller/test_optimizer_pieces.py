"""PILQR's defining pieces, each pinned so that removing it fails a test (issue 13, item 11).

``tests/services/controller/mutations.py`` applies each mutation to a copy of the source
and checks that these tests catch it (``test_mutations.py`` runs it).
"""

import numpy as np
import pytest

from services.controller.config import ControllerConfig
from services.controller.cost import QuadraticCost, evaluate_samples
from services.controller.dynamics import GMMPrior, LinearDynamics, fit_dynamics
from services.controller.lqr import approximated_cost, lqr_update
from services.controller.node import ControllerNode
from services.controller.optimizer import TrajectoryOptimizer
from services.controller.pi2 import cost_to_go, pi2_update, solve_temperatures
from services.controller.toy import PointMassEnv, reach_cost

T = 30


class _LinearEnv:
    """x' = A x + B u exactly (no process noise): the fitted linear model is right."""

    A = np.array([[1.0, 0.1], [0.0, 0.9]])
    B = np.array([[0.0], [0.1]])

    def reset(self, seed: int) -> np.ndarray:
        self._x = np.zeros(2)  # the same start every time: the model replays from x0mu
        return self._x.copy()

    def step(self, u: np.ndarray) -> np.ndarray:
        self._x = self.A @ self._x + self.B @ np.asarray(u, float)
        return self._x.copy()


def _linear_cost(T: int) -> QuadraticCost:
    target = np.zeros((T, 2))
    target[:, 0] = np.linspace(0.0, 1.0, T)
    return QuadraticCost(np.diag([10.0, 0.1]), np.array([[1e-2]]), target)


def _toy_samples(seed=0):
    cfg = ControllerConfig(algorithm="pilqr", rollouts=8, episode_length=T, init_var=(1.0, 1.0), seed=seed)
    cost = reach_cost(2, T, np.array([1.0, 0.5]))
    node = ControllerNode(cfg, [PointMassEnv(2, coulomb=1.0, max_force=2.0)], cost)
    return cfg, cost, node.policy, node.collect()


@pytest.mark.unit
@pytest.mark.slow
def test_pilqr_update_is_lqr_gains_with_pi2_on_the_residual():
    """One update, rebuilt from its parts: K from the KL-bounded LQR step, k and cov from PI2
    on the residual cost with temperatures from the full cost-to-go (Chebotar et al. 2017), raised
    where the residual's own would be higher (its weights never sharper than the KL bound allows)."""
    cfg, cost, pol, samples = _toy_samples()
    new, _ = TrajectoryOptimizer(cfg).update(pol, samples, cost)

    cs, approx = evaluate_samples(cost, samples.X, samples.U)
    prior = GMMPrior(cfg.prior.max_clusters, cfg.prior.min_samples_per_cluster, cfg.prior.max_samples,
                     cfg.prior.strength, cfg.seed, cfg.prior.em_iterations)
    prior.update(samples.X, samples.U)
    dyn = fit_dynamics(samples.X, samples.U, prior, cfg.dynamics_regularization, cfg.initial_state_var)
    lqr = lqr_update(pol, dyn, approx, cfg.kl_bounds(), 1.0, cfg.min_eta, cfg.max_eta,
                     cfg.kl_tolerance, cfg.eta_iterations).policy
    residual = cs - approximated_cost(samples.noise, pol, dyn, approx)
    ffw = lqr.k + np.einsum("tij,ntj->nti", lqr.chol, samples.noise)
    temps_full = solve_temperatures(cost_to_go(cs), cfg.pi2.kl_threshold, cfg.pi2.min_temperature)
    temps_res = solve_temperatures(cost_to_go(residual), cfg.pi2.kl_threshold, cfg.pi2.min_temperature)
    k, cov, _ = pi2_update(ffw, residual, lqr.cov, temperatures=np.maximum(temps_full, temps_res), covariance_damping=2.0)

    np.testing.assert_allclose(new.K, lqr.K, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(new.k, k, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(new.cov, cov, rtol=1e-7, atol=1e-12)

    # Each alternative is far from it, so the comparison above can tell them apart.
    def dist(kk):
        return float(np.max(np.abs(kk - k)))

    k_full, _, _ = pi2_update(ffw, cs, lqr.cov, temperatures=temps_full)
    k_res_t, _, _ = pi2_update(ffw, residual, lqr.cov, temperatures=temps_res)
    k_full_t, _, _ = pi2_update(ffw, residual, lqr.cov, temperatures=temps_full)
    for alt in (lqr.k, k_full, k_res_t, k_full_t):
        assert dist(alt) > 1e-2


@pytest.mark.unit
@pytest.mark.slow
def test_step_multiplier_doubles_when_the_model_is_right_up_to_the_schedule():
    """Exact linear dynamics: the residual is ~0, so the multiplier doubles each update
    (from the second) until it meets the per-step max schedule 10 -> 5."""
    T = 20
    cfg = ControllerConfig(algorithm="pilqr", rollouts=8, episode_length=T, init_var=(0.5,), seed=0)
    node = ControllerNode(cfg, [_LinearEnv()], _linear_cost(T))
    lo, hi = cfg.step_mult_bounds()
    ratios, mults = [], []
    for _ in range(6):
        _, info = node.step()
        ratios.append(info.residual_ratio)
        mults.append(node.optimizer.step_mult.copy())
    assert np.isnan(ratios[0]) and np.all(np.array(ratios[1:]) < cfg.res_ratio_inc)
    np.testing.assert_allclose(mults[0], 1.0)
    for i in range(1, 6):
        np.testing.assert_allclose(mults[i], np.minimum(2.0**i, hi))
    np.testing.assert_allclose(hi[[0, -1]], [10.0, 5.0])


@pytest.mark.unit
def test_res_percent_rule_halves_and_doubles_per_step():
    cfg = ControllerConfig(algorithm="pilqr", episode_length=4, init_var=(1.0,))
    opt = TrajectoryOptimizer(cfg)
    cs = np.ones((2, 4))
    residual = np.zeros((2, 4))
    residual[:, 0] = 4.0  # steps 0: residual-to-go 4 of 4+4 -> halve
    residual[:, 2] = 0.3  # step 2: 0.3 / 2 -> 0.15, keep; step 1: 0.3/3 = 0.1, keep; step 3: 0 -> double
    ratio0 = opt._res_percent_step(residual, cs)
    assert ratio0 == pytest.approx(4.3 / 4.0)
    np.testing.assert_allclose(opt.step_mult, [0.5, 1.0, 1.0, 2.0])


@pytest.mark.unit
def test_approximated_cost_replays_each_samples_noise_through_policy_and_model(lq):
    """On an exactly linear system with a quadratic cost and no dynamics noise, the model's
    cost of each sample's noise sequence is that sample's actual cost: the residual is 0."""
    dyn = LinearDynamics.time_invariant(lq.A, lq.B, lq.c, lq.T, lq.x0)
    pol = lq.prev
    noise = np.random.default_rng(4).standard_normal((5, lq.T, lq.dU))
    X = np.zeros((5, lq.T, lq.dX))
    U = np.zeros((5, lq.T, lq.dU))
    for n in range(5):
        x = lq.x0.copy()
        for t in range(lq.T):
            u = pol.act(t, x, noise[n, t])
            X[n, t], U[n, t] = x, u
            x = lq.A @ x + lq.B @ u + lq.c
    cs, approx = evaluate_samples(lq.cost, X, U)
    model = approximated_cost(noise, pol, dyn, approx)
    np.testing.assert_allclose(model, cs, rtol=1e-8, atol=1e-8)
    # The noise matters: the samples' costs differ from each other.
    assert np.ptp(cs.sum(1)) > 0.1 * cs.sum(1).mean()
