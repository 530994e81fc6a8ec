import numpy as np
import pytest

from services.controller.policy import LinearGaussianPolicy, clamp_to_override, guess_dynamics, init_lqr


def _random_policy(T=5, dU=2, dX=3, seed=0):
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((T, dU, dU))
    cov = M @ np.swapaxes(M, 1, 2) + 0.1 * np.eye(dU)
    return LinearGaussianPolicy.from_cov(rng.standard_normal((T, dU, dX)), rng.standard_normal((T, dU)), cov)


@pytest.mark.unit
def test_from_cov_consistency():
    p = _random_policy()
    np.testing.assert_allclose(p.chol @ np.swapaxes(p.chol, 1, 2), p.cov, atol=1e-12)
    np.testing.assert_allclose(p.inv_cov @ p.cov, np.broadcast_to(np.eye(2), p.cov.shape), atol=1e-10)
    assert np.allclose(np.triu(p.chol[0], 1), 0)


@pytest.mark.unit
def test_save_load_round_trip(tmp_path):
    p = _random_policy()
    path = tmp_path / "policy.npz"
    p.save(path)
    q = LinearGaussianPolicy.load(path)
    for name in ("K", "k", "cov", "chol", "inv_cov"):
        np.testing.assert_allclose(getattr(q, name), getattr(p, name), rtol=1e-12, atol=1e-14)
    rng1, rng2 = np.random.default_rng(5), np.random.default_rng(5)
    x = np.ones(3)
    np.testing.assert_allclose(p.sample(2, x, rng1)[0], q.sample(2, x, rng2)[0])


@pytest.mark.unit
def test_load_rejects_non_policy(tmp_path):
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="missing"):
        LinearGaussianPolicy.load(tmp_path / "x.npz")


@pytest.mark.unit
def test_shape_errors_name_the_field():
    p = _random_policy()
    with pytest.raises(ValueError, match="'k'"):
        LinearGaussianPolicy(p.K, p.k[:, :1], p.cov, p.chol, p.inv_cov)
    with pytest.raises(ValueError, match="positive definite"):
        LinearGaussianPolicy.from_cov(p.K, p.k, -p.cov)


@pytest.mark.unit
@pytest.mark.slow
def test_sample_statistics():
    p = _random_policy()
    rng = np.random.default_rng(0)
    x = np.array([0.5, -1.0, 2.0])
    us = np.array([p.sample(1, x, rng)[0] for _ in range(20000)])
    np.testing.assert_allclose(us.mean(0), p.K[1] @ x + p.k[1], atol=0.05)
    np.testing.assert_allclose(np.cov(us.T), p.cov[1], atol=0.1)


@pytest.mark.unit
def test_init_lqr_without_guess_is_zero_mean_with_init_variance():
    var = np.array([0.001, 0.001, 0.001, 0.02])
    p = init_lqr(np.arange(6.0), 4, 10, var)
    np.testing.assert_allclose(p.K, 0)
    np.testing.assert_allclose(p.k, 0)
    np.testing.assert_allclose(p.cov, np.broadcast_to(np.diag(var), (10, 4, 4)))


@pytest.mark.unit
def test_init_lqr_with_guess_holds_the_initial_position():
    # Δ-position actions on state 0..1: the policy pulls x back to x0 and is quieter.
    x0 = np.array([0.3, -0.2, 5.0])
    p = init_lqr(x0, 2, 8, 0.01, guess_dynamics(3, 2, {0: 0, 1: 1}), stiffness_idx=[0, 1])
    assert np.all(np.diagonal(p.K[0, :, :2]) < 0)
    np.testing.assert_allclose(p.K[:, :, 2], 0, atol=1e-12)
    np.testing.assert_allclose(p.K[0] @ x0 + p.k[0], 0, atol=1e-10)  # no push at x0
    assert np.all(np.diagonal(p.cov[0]) < 0.01)


@pytest.mark.unit
def test_clamp_to_override():
    p = _random_policy(T=4, dU=2)
    ov = np.full((4, 2), np.nan)
    ov[:, 1] = [1.0, 1.0, 0.0, 0.0]
    q = clamp_to_override(p, ov, 1e-8)
    np.testing.assert_allclose(q.K[:, 1], 0)
    np.testing.assert_allclose(q.k[:, 1], ov[:, 1])
    np.testing.assert_allclose(q.cov[:, 1, 1], 1e-8)
    np.testing.assert_allclose(q.cov[:, 0, 1], 0)
    np.testing.assert_allclose(q.K[:, 0], p.K[:, 0])
    with pytest.raises(ValueError, match="action_override"):
        clamp_to_override(p, np.zeros((3, 2)), 1e-8)
