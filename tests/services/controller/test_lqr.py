import numpy as np
import pytest

from services.controller.cost import QuadraticCostApprox
from services.controller.lqr import approximated_cost, backward, estimate_cost, forward, kl_per_step, lqr_update
from services.controller.policy import LinearGaussianPolicy

pytestmark = pytest.mark.unit


def test_backward_with_vanishing_eta_is_optimal_against_perturbations(lq):
    # The code's own LQR solution (not the reference): perturbing its gains or feedforward
    # raises the model's expected cost.
    pol, _ = backward(lq.prev, lq.dyn, lq.approx, np.full(lq.T, 1e-10))
    cov = np.repeat(1e-6 * np.eye(lq.dU)[None], lq.T, axis=0)
    best = estimate_cost(LinearGaussianPolicy.from_cov(pol.K, pol.k, cov), lq.dyn, lq.approx).sum()
    rng = np.random.default_rng(1)
    for _ in range(5):
        for K, k in ((pol.K + 0.05 * rng.standard_normal(pol.K.shape), pol.k), (pol.K, pol.k + 0.05 * rng.standard_normal(pol.k.shape))):
            assert estimate_cost(LinearGaussianPolicy.from_cov(K, k, cov), lq.dyn, lq.approx).sum() > best


def test_backward_with_vanishing_eta_is_the_riccati_solution(lq):
    K_ref, k_ref = lq.riccati()
    pol, eta = backward(lq.prev, lq.dyn, lq.approx, np.full(lq.T, 1e-10))
    np.testing.assert_array_equal(eta, 1e-10)
    np.testing.assert_allclose(pol.K, K_ref, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(pol.k, k_ref, rtol=1e-6, atol=1e-7)


def test_lqr_update_with_huge_bound_reaches_the_optimum(lq):
    K_ref, k_ref = lq.riccati()
    res = lqr_update(lq.prev, lq.dyn, lq.approx, kl_bound=np.full(lq.T, 1e9), min_eta=1e-9)
    assert res.converged
    np.testing.assert_allclose(res.eta, 1e-9)
    np.testing.assert_allclose(res.policy.K, K_ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(res.policy.k, k_ref, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("bound", [0.05, 0.5, 2.0])
def test_each_step_kl_within_tolerance_of_its_bound(lq, bound):
    bounds = np.linspace(bound, 0.5 * bound, lq.T)
    tol = 0.1
    res = lqr_update(lq.prev, lq.dyn, lq.approx, bounds, eta0=1.0, tolerance=tol)
    assert res.converged
    mu, sigma = forward(res.policy, lq.dyn)
    kl = kl_per_step(res.policy, lq.prev, mu, sigma)
    np.testing.assert_allclose(kl, res.kl)
    assert np.all(kl <= (1 + tol) * bounds)
    active = res.eta > 1e-8 * 1.0001
    assert active.any()
    assert np.all(np.abs(kl[active] - bounds[active]) <= tol * bounds[active])
    # A tighter bound means a smaller move towards the optimum.
    ref_cost = estimate_cost(lq.prev, lq.dyn, lq.approx).sum()
    assert estimate_cost(res.policy, lq.dyn, lq.approx).sum() < ref_cost


def test_forward_marginals_and_kl_match_monte_carlo(lq):
    rng = np.random.default_rng(3)
    res = lqr_update(lq.prev, lq.dyn, lq.approx, np.full(lq.T, 0.3))
    pol, prev = res.policy, lq.prev
    mu, sigma = forward(pol, lq.dyn)
    n = 20000
    x = rng.multivariate_normal(lq.dyn.x0mu, lq.dyn.x0sigma, size=n)
    kl_mc = np.zeros(lq.T)
    for t in range(lq.T):
        u = x @ pol.K[t].T + pol.k[t] + rng.standard_normal((n, lq.dU)) @ pol.chol[t].T
        if t in (0, lq.T // 2, lq.T - 1):
            np.testing.assert_allclose(x.mean(0), mu[t, : lq.dX], atol=0.05)
            np.testing.assert_allclose(np.cov(x.T), sigma[t, : lq.dX, : lq.dX], atol=0.05)
            np.testing.assert_allclose(u.mean(0), mu[t, lq.dX :], atol=0.05)
        # KL(new(.|x) || prev(.|x)) per state sample, Gaussian closed form.
        m1 = x @ pol.K[t].T + pol.k[t]
        m0 = x @ prev.K[t].T + prev.k[t]
        P0 = np.linalg.inv(prev.cov[t])
        d = m0 - m1
        kl_x = 0.5 * (
            np.trace(P0 @ pol.cov[t]) - lq.dU
            + np.einsum("ni,ij,nj->n", d, P0, d)
            + np.log(np.linalg.det(prev.cov[t]) / np.linalg.det(pol.cov[t]))
        )
        kl_mc[t] = kl_x.mean()
        x = np.concatenate([x, u], 1) @ lq.dyn.Fm[t].T + lq.dyn.fv[t]
        x += rng.multivariate_normal(np.zeros(lq.dX), lq.dyn.cov[t], size=n)
    np.testing.assert_allclose(kl_per_step(pol, prev, mu, sigma), kl_mc, rtol=0.05, atol=5e-3)


def test_non_pd_q_raises_eta_instead_of_failing(lq):
    # A cost concave in u: Q_uu is negative definite, so small eta cannot be used.
    D = lq.dX + lq.dU
    Cm = np.zeros((lq.T, D, D))
    Cm[:, lq.dX :, lq.dX :] = -5.0 * np.eye(lq.dU)
    concave = QuadraticCostApprox(Cm, np.zeros((lq.T, D)), np.zeros(lq.T))
    pol, eta = backward(lq.prev, lq.dyn, concave, np.full(lq.T, 1e-3))
    assert np.all(eta > 1e-3)
    # prec = Quu/eta + P_prev must be PD: eta > 5 / (1/0.5) = 2.5
    assert np.all(eta > 2.5)
    assert np.all(np.linalg.eigvalsh(pol.inv_cov) > 0)
    res = lqr_update(lq.prev, lq.dyn, concave, np.full(lq.T, 0.1))
    assert np.all(res.kl <= 1.1 * 0.1)


def test_approximated_cost_without_noise_is_the_mean_model_cost(lq):
    # With zero dynamics noise and x0 variance, replaying zero noise gives the model cost.
    dyn = type(lq.dyn)(lq.dyn.Fm, lq.dyn.fv, 0 * lq.dyn.cov, lq.dyn.x0mu, 0 * lq.dyn.x0sigma)
    pol = LinearGaussianPolicy.from_cov(lq.prev.K, lq.prev.k, 1e-12 * lq.prev.cov)
    c = approximated_cost(np.zeros((2, lq.T, lq.dU)), pol, dyn, lq.approx)
    np.testing.assert_allclose(c[0], estimate_cost(pol, dyn, lq.approx), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(c[0], c[1])


@pytest.mark.parametrize("bound", [0.05, 0.5, 2.0])
def test_total_mode_bounds_the_summed_kl_with_one_dual(lq, bound):
    bounds = np.linspace(bound, 0.5 * bound, lq.T)
    res = lqr_update(lq.prev, lq.dyn, lq.approx, bounds, eta0=1.0, tolerance=0.1, mode="total")
    assert res.converged
    assert np.ptp(res.eta) == 0  # one dual for all steps
    mu, sigma = forward(res.policy, lq.dyn)
    kl = kl_per_step(res.policy, lq.prev, mu, sigma)
    assert abs(kl.sum() - bounds.sum()) <= 0.1 * bounds.sum()
    # It spends the budget unevenly (that is the difference from per-step bounds).
    per_step = lqr_update(lq.prev, lq.dyn, lq.approx, bounds, eta0=1.0, tolerance=0.1)
    assert np.ptp(per_step.eta) > 0
    assert np.max(np.abs(kl - bounds)) > 0.1 * bounds.max()


def test_total_mode_with_huge_bound_is_plain_lqr(lq):
    K_ref, k_ref = lq.riccati()
    res = lqr_update(lq.prev, lq.dyn, lq.approx, np.full(lq.T, 1e9), min_eta=1e-9, mode="total")
    assert res.converged
    np.testing.assert_allclose(res.policy.K, K_ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(res.policy.k, k_ref, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="mode"):
        lqr_update(lq.prev, lq.dyn, lq.approx, np.full(lq.T, 1.0), mode="sum")
