import numpy as np
import pytest

from services.controller.dynamics import GMMPrior, fit_dynamics


def _rollouts(A, B, c, N, T, noise, rng):
    dX, dU = B.shape
    X = np.zeros((N, T, dX))
    U = rng.standard_normal((N, T, dU))
    X[:, 0] = rng.standard_normal((N, dX))
    for t in range(T - 1):
        X[:, t + 1] = X[:, t] @ A.T + U[:, t] @ B.T + c + noise * rng.standard_normal((N, dX))
    return X, U


@pytest.fixture
def system():
    rng = np.random.default_rng(0)
    dX, dU = 3, 2
    A = np.eye(dX) + 0.2 * rng.standard_normal((dX, dX))
    B = rng.standard_normal((dX, dU))
    c = rng.standard_normal(dX)
    return A, B, c, rng


@pytest.mark.parametrize("with_prior", [False, True])
def test_fit_recovers_known_linear_system(system, with_prior):
    A, B, c, rng = system
    dX, dU = B.shape
    noise = 0.01
    X, U = _rollouts(A, B, c, N=40, T=10, noise=noise, rng=rng)
    prior = None
    if with_prior:
        prior = GMMPrior(max_clusters=4, min_samples_per_cluster=20, max_samples=40, seed=0)
        prior.update(X, U)
    dyn = fit_dynamics(X, U, prior)
    assert dyn.Fm.shape == (10, dX, dX + dU)
    for t in range(9):
        np.testing.assert_allclose(dyn.Fm[t, :, :dX], A, atol=0.02)
        np.testing.assert_allclose(dyn.Fm[t, :, dX:], B, atol=0.02)
        np.testing.assert_allclose(dyn.fv[t], c, atol=0.02)
        # Residual covariance ~ noise^2 I (up to the prior's pull and sampling error).
        assert np.all(np.abs(np.diag(dyn.cov[t]) - noise**2) < 5 * noise**2)
    np.testing.assert_allclose(dyn.x0mu, X[:, 0].mean(0))


def test_prior_makes_underdetermined_fit_sensible(system):
    # N = 4 rollouts < dX + dU = 5: plain least squares is ill posed, the prior pools
    # the transitions of all steps (and earlier batches) of this time-invariant system.
    A, B, c, rng = system
    dX = A.shape[0]
    prior = GMMPrior(max_clusters=2, min_samples_per_cluster=40, max_samples=20, seed=0)
    for _ in range(4):
        X, U = _rollouts(A, B, c, N=4, T=20, noise=0.01, rng=rng)
        prior.update(X, U)
    dyn = fit_dynamics(X, U, prior)
    errs = [np.abs(dyn.Fm[t, :, :dX] - A).max() for t in range(19)]
    assert np.median(errs) < 0.1
    plain = fit_dynamics(X, U, None)
    assert np.median([np.abs(plain.Fm[t, :, :dX] - A).max() for t in range(19)]) > np.median(errs)


def test_prior_keeps_only_max_samples_rollouts(system):
    A, B, c, rng = system
    prior = GMMPrior(max_samples=6)
    for _ in range(3):
        prior.update(*_rollouts(A, B, c, N=4, T=5, noise=0.01, rng=rng))
    assert prior.X.shape[0] == 6


def test_fit_rejects_bad_input(system):
    A, B, c, rng = system
    X, U = _rollouts(A, B, c, N=1, T=5, noise=0.01, rng=rng)
    with pytest.raises(ValueError, match="fewer than 2"):
        fit_dynamics(X, U, None)
    with pytest.raises(ValueError, match="must be"):
        fit_dynamics(X[0], U[0], None)
