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


@pytest.mark.unit
def test_fit_recovers_known_linear_system(system):
    # Plain least squares with plenty of rollouts (the prior barely matters at N=40: see the
    # few-rollout tests below for where it does).
    A, B, c, rng = system
    dX, dU = B.shape
    noise = 0.01
    X, U = _rollouts(A, B, c, N=40, T=10, noise=noise, rng=rng)
    dyn = fit_dynamics(X, U, None)
    assert dyn.Fm.shape == (10, dX, dX + dU)
    for t in range(9):
        np.testing.assert_allclose(dyn.Fm[t, :, :dX], A, atol=0.02)
        np.testing.assert_allclose(dyn.Fm[t, :, dX:], B, atol=0.02)
        np.testing.assert_allclose(dyn.fv[t], c, atol=0.02)
        # Residual covariance ~ noise^2 I (up to the prior's pull and sampling error).
        assert np.all(np.abs(np.diag(dyn.cov[t]) - noise**2) < 5 * noise**2)
    np.testing.assert_allclose(dyn.x0mu, X[:, 0].mean(0))


@pytest.mark.unit
@pytest.mark.slow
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


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_prior_with_three_rollouts_recovers_dynamics_and_noise(seed):
    """N=3 rollouts per step for dX+dU=5 unknowns per row: only the prior (pooled over steps
    and batches, counted as ~n0 = strength rollouts) makes the fit possible. The posterior
    scatter is divided by N + n0; without n0 the noise estimate is (N + n0) / N too big."""
    rng = np.random.default_rng(seed)
    dX, dU = 3, 2
    A = np.eye(dX) + 0.2 * rng.standard_normal((dX, dX))
    B = rng.standard_normal((dX, dU))
    c = rng.standard_normal(dX)
    noise = 0.01
    prior = GMMPrior(max_clusters=2, min_samples_per_cluster=40, max_samples=20, seed=0, strength=5.0)
    for _ in range(5):
        X, U = _rollouts(A, B, c, N=3, T=20, noise=noise, rng=rng)
        prior.update(X, U)
    _, _, m, n0 = prior.eval(np.zeros((1, 2, 2 * dX + dU)))
    assert m == 5.0 and n0 == pytest.approx(5.0 * (prior.n_points - 2 - 2 * dX - dU) / prior.n_points)
    dyn = fit_dynamics(X, U, prior)
    assert np.median([np.abs(dyn.Fm[t, :, :dX] - A).max() for t in range(19)]) < 0.01
    assert np.median([np.abs(dyn.Fm[t, :, dX:] - B).max() for t in range(19)]) < 0.01
    ratio = np.median([np.diag(dyn.cov[t]) / noise**2 for t in range(19)])
    assert 0.6 < ratio < 1.4


@pytest.mark.unit
def test_prior_keeps_only_max_samples_rollouts(system):
    A, B, c, rng = system
    prior = GMMPrior(max_samples=6)
    for _ in range(3):
        prior.update(*_rollouts(A, B, c, N=4, T=5, noise=0.01, rng=rng))
    assert prior.X.shape[0] == 6


@pytest.mark.unit
def test_fit_rejects_bad_input(system):
    A, B, c, rng = system
    X, U = _rollouts(A, B, c, N=1, T=5, noise=0.01, rng=rng)
    with pytest.raises(ValueError, match="fewer than 2"):
        fit_dynamics(X, U, None)
    with pytest.raises(ValueError, match="must be"):
        fit_dynamics(X[0], U[0], None)


@pytest.mark.unit
def test_optimizer_fits_dynamics_on_the_commands_the_lqr_plans_with(system):
    """LQR plans the policy's command u with the fitted model, so the fit maps the command to
    the next state, the env's limits included. The env applies half of every command: the
    model's B is half the system's (the ablation ``dynamics_actions="applied"`` fits the
    system's B and then over-predicts every planned command by 2x)."""
    from services.controller.config import ControllerConfig, PriorConfig
    from services.controller.optimizer import TrajectoryOptimizer
    from services.controller.samples import Samples

    A, B, c, rng = system
    dX, dU = B.shape
    X, applied = _rollouts(A, B, c, N=40, T=6, noise=0.001, rng=rng)
    commanded = 2.0 * applied
    cfg = ControllerConfig(episode_length=6, rollouts=40, init_var=(1.0,) * dU, prior=PriorConfig(strength=0.0))
    dyn = TrajectoryOptimizer(cfg)._fit(Samples(X, commanded, np.zeros_like(commanded), applied=applied))
    for t in range(5):
        np.testing.assert_allclose(dyn.Fm[t, :, dX:], B / 2, atol=0.02)
    ablation = TrajectoryOptimizer(cfg.with_(dynamics_actions="applied"))._fit(
        Samples(X, commanded, np.zeros_like(commanded), applied=applied))
    np.testing.assert_allclose(ablation.Fm[0, :, dX:], B, atol=0.02)
    with pytest.raises(ValueError, match="dynamics_actions"):
        ControllerConfig(dynamics_actions="executed")


@pytest.mark.unit
def test_the_model_predicts_where_the_policys_own_commands_lead_under_a_clamp():
    """The defect behind push-straight seed 2's plateau: the policy's mean commands beyond the
    env's limit (there: 1-4 cm below the workspace floor at every pushing step), the env applies
    the limit. Fitted on the applied action the model is right about applied actions but LQR
    plans commands with it: for the policy's mean command it predicts the full, unclamped
    motion (here 1 cm too far per step). Fitted on the command, its prediction for the mean
    command is where the env actually goes."""
    from services.controller.config import ControllerConfig, PriorConfig
    from services.controller.optimizer import TrajectoryOptimizer
    from services.controller.samples import Samples

    rng = np.random.default_rng(1)
    N, T, limit = 40, 5, 0.03
    x = np.zeros((N, T, 1))
    x[:, 0, 0] = 0.002 * rng.standard_normal(N)
    u = 0.04 + 0.01 * rng.standard_normal((N, T, 1))  # mean 4 cm: clamped in ~84 % of steps
    a = np.minimum(u, limit)
    for t in range(T - 1):
        x[:, t + 1] = x[:, t] + a[:, t]
    cfg = ControllerConfig(episode_length=T, rollouts=N, init_var=(1e-4,), prior=PriorConfig(strength=0.0))
    samples = Samples(x, u, np.zeros_like(u), applied=a)

    def mean_prediction_error(actions: str) -> float:
        dyn = TrajectoryOptimizer(cfg.with_(dynamics_actions=actions))._fit(samples)
        xu = np.concatenate([x[:, :-1].mean(axis=0), np.full((T - 1, 1), 0.04)], axis=1)  # the mean command
        pred = np.einsum("tij,tj->ti", dyn.Fm[:-1], xu) + dyn.fv[:-1]
        return float(np.abs(pred - x[:, 1:].mean(axis=0)).max())

    assert mean_prediction_error("commanded") < 0.002
    assert mean_prediction_error("applied") > 0.008  # the old fit: the clamped excess, ~1 cm per step
