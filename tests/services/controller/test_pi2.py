import numpy as np
import pytest

from services.controller.pi2 import cost_to_go, normalized, pi2_update, solve_temperatures

pytestmark = pytest.mark.unit


def _weight_kl(ctg, eta):
    z = -normalized(ctg) / eta
    w = np.exp(z - z.max(0))
    w /= w.sum(0)
    return np.sum(w * np.log(np.maximum(w * ctg.shape[0], 1e-300)), axis=0)


def test_cost_to_go():
    c = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_allclose(cost_to_go(c), [[6.0, 5.0, 3.0]])


def test_temperatures_meet_the_kl_threshold():
    rng = np.random.default_rng(0)
    ctg = cost_to_go(rng.exponential(size=(20, 8)) * np.linspace(1, 100, 8))
    eps = 0.5
    eta = solve_temperatures(ctg, eps, 1e-6)
    # Stationarity of the REPS dual: KL(weights || uniform) equals the threshold.
    np.testing.assert_allclose(_weight_kl(ctg, eta), eps, rtol=2e-2)
    # On the normalised cost-to-go the temperature is in units of the step's spread: the cost's scale
    # and offset leave it (nearly: the spread floor) unchanged.
    np.testing.assert_allclose(solve_temperatures(10 * ctg + 3, eps, 1e-6), eta, rtol=1e-3)


def test_temperatures_from_the_full_cost_do_not_collapse_the_residuals_covariance():
    """PILQR weights the residual cost with the full cost's temperatures. push-straight's second
    iteration: the residual's spread many times the full cost's; weighted in absolute units the
    weights went one-hot at every step and the damped covariance fell to 1e-6 of the old one.
    Normalised per step, the weighting keeps its sharpness and the covariance its scale."""
    rng = np.random.default_rng(3)
    N, T, dU = 8, 30, 4
    samples = rng.standard_normal((N, T, dU)) * 0.01
    full = rng.exponential(size=(N, T)) * 0.1
    residual = full + rng.standard_normal((N, T)) * 2.0  # spread ~20x the full cost's
    cov_old = np.repeat(1e-4 * np.eye(dU)[None], T, 0)
    eta = solve_temperatures(cost_to_go(full), 1.0, 1e-3)
    _, cov, _ = pi2_update(samples, residual, cov_old, temperatures=eta, covariance_damping=2.0)
    scale = np.trace(cov, axis1=1, axis2=2) / np.trace(cov_old, axis1=1, axis2=2)
    assert scale.min() > 0.05, scale.min()  # absolute units (the defect): ~1e-6 at every step


def test_pi2_moves_the_mean_towards_cheap_samples():
    rng = np.random.default_rng(1)
    N, T, dU = 64, 5, 2
    samples = rng.standard_normal((N, T, dU))
    costs = np.zeros((N, T))
    costs[:, -1] = np.sum((samples[:, -1] - 1.0) ** 2, axis=1)  # best near u = 1 at the last step
    cov_old = np.repeat(np.eye(dU)[None], T, 0)
    mean, cov, eta = pi2_update(samples, costs, cov_old, kl_threshold=1.0, covariance_damping=0.0)
    assert np.all(mean[-1] > 0.3)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    _, cov_d, _ = pi2_update(samples, costs, cov_old, kl_threshold=1.0, covariance_damping=2.0)
    # Damped: a scalar multiple of the old covariance.
    np.testing.assert_allclose(cov_d / cov_d[:, :1, :1], cov_old, atol=1e-12)


def test_temperatures_per_step_when_cost_to_go_spans_1e4():
    # Cost-to-go from ~1e4 at the first steps down to ~1 at the last: a joint solve over the
    # sum of the duals stops at the big steps' accuracy (weight KL 0.83-1.07 at the small
    # ones); each step solved on its own meets the threshold everywhere.
    for seed in range(3):
        rng = np.random.default_rng(seed)
        ctg = cost_to_go(rng.exponential(size=(20, 30)) * np.logspace(3.5, -0.5, 30))
        assert ctg[:, 0].std() / ctg[:, -1].std() > 1e3
        eta = solve_temperatures(ctg, 1.0, 1e-6)
        np.testing.assert_allclose(_weight_kl(ctg, eta), 1.0, atol=5e-3)


def test_damping_is_the_power_of_the_covariance_ratio():
    """Damped covariance = (tr(P_old Σ_w) / dU)^(1/damping) · Σ_old (Chebotar et al. 2017)."""
    rng = np.random.default_rng(2)
    N, T, dU = 40, 3, 2
    samples = rng.standard_normal((N, T, dU))  # spread ~1 against an old covariance of 4 I
    costs = rng.exponential(size=(N, T))
    cov_old = np.repeat(4.0 * np.eye(dU)[None], T, 0)
    eta = solve_temperatures(cost_to_go(costs), 1.0, 1e-3)
    z = -normalized(cost_to_go(costs)) / eta
    w = np.exp(z - z.max(0))
    w /= w.sum(0)
    mean = np.einsum("nt,ntu->tu", w, samples)
    d = samples - mean
    cov_w = np.einsum("nt,nti,ntj->tij", w, d, d)
    ratio = np.einsum("tij,tji->t", np.linalg.inv(cov_old), cov_w) / dU
    assert np.all(ratio < 0.5)  # so the power changes the result a lot
    for damping in (2.0, 4.0):
        m, cov, _ = pi2_update(samples, costs, cov_old, temperatures=eta, covariance_damping=damping)
        np.testing.assert_allclose(m, mean, rtol=1e-10)
        np.testing.assert_allclose(cov, ratio[:, None, None] ** (1 / damping) * cov_old, rtol=1e-10)
    _, cov0, _ = pi2_update(samples, costs, cov_old, temperatures=eta, covariance_damping=0.0)
    np.testing.assert_allclose(cov0, cov_w, rtol=1e-10)
