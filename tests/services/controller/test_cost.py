import numpy as np
import pytest

from services.controller.cost import (
    Cost,
    CostGroup,
    QuadraticCost,
    StandInEndEffectorCost,
    StateTargetCost,
    evaluate_samples,
)

pytestmark = pytest.mark.unit


def _cost():
    T = 6
    rng = np.random.default_rng(0)
    return StateTargetCost(
        {
            "hand": CostGroup((0, 1, 2), rng.standard_normal((T, 3)), weight=2.0, l1=1.0, l2=0.5, alpha=1e-2),
            "object": CostGroup((3, 4), np.array([0.1, -0.2]), weight=1.0, l1=1.0, l2=0.0, alpha=1e-3,
                                time_weights=np.linspace(0.5, 2.0, T)),
        },
        action_weight=np.array([1e-2, 2e-2]),
    ), T


def test_state_target_cost_matches_the_formula():
    cost, T = _cost()
    rng = np.random.default_rng(1)
    X, U = rng.standard_normal((T, 6)), rng.standard_normal((T, 2))
    g = cost.groups
    d1 = X[:, :3] - g["hand"].target
    d2 = X[:, 3:5] - g["object"].target
    r1, r2 = np.sum(d1**2, 1), np.sum(d2**2, 1)
    want = (
        2.0 * (0.25 * r1 + np.sqrt(1e-2 + r1))
        + np.linspace(0.5, 2.0, T) * np.sqrt(1e-3 + r2)
        + 0.5 * (1e-2 * U[:, 0] ** 2 + 2e-2 * U[:, 1] ** 2)
    )
    np.testing.assert_allclose(cost.eval(X, U).l, want)
    assert isinstance(cost, Cost)


def test_state_target_cost_derivatives_by_finite_differences():
    cost, T = _cost()
    rng = np.random.default_rng(2)
    X, U = rng.standard_normal((T, 6)), rng.standard_normal((T, 2))
    c = cost.eval(X, U)
    h = 1e-6
    for i in range(6):
        Xp, Xm = X.copy(), X.copy()
        Xp[:, i] += h
        Xm[:, i] -= h
        cp, cm = cost.eval(Xp, U), cost.eval(Xm, U)
        np.testing.assert_allclose(c.lx[:, i], (cp.l - cm.l) / (2 * h), rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(c.lxx[:, :, i], (cp.lx - cm.lx) / (2 * h), rtol=1e-4, atol=1e-6)
    for j in range(2):
        Up, Um = U.copy(), U.copy()
        Up[:, j] += h
        Um[:, j] -= h
        np.testing.assert_allclose(c.lu[:, j], (cost.eval(X, Up).l - cost.eval(X, Um).l) / (2 * h), rtol=1e-5)
    np.testing.assert_allclose(c.lux, 0)
    assert np.all(np.linalg.eigvalsh(c.lxx) > -1e-12)  # convex terms


def test_quadratic_approximation_is_exact_for_a_quadratic_cost():
    rng = np.random.default_rng(3)
    T, dX, dU = 5, 3, 2
    M = rng.standard_normal((dX, dX))
    cost = QuadraticCost(M @ M.T, np.eye(dU), rng.standard_normal((T, dX)))
    X, U = rng.standard_normal((4, T, dX)), rng.standard_normal((4, T, dU))
    cs, approx = evaluate_samples(cost, X, U)
    np.testing.assert_allclose(approx.evaluate(np.concatenate([X, U], 2)), cs, rtol=1e-10, atol=1e-10)
    Y = rng.standard_normal((T, dX + dU))
    np.testing.assert_allclose(approx.evaluate(Y), cost.eval(Y[:, :dX], Y[:, dX:]).l, rtol=1e-10, atol=1e-10)


def test_quadratic_approximation_averages_the_local_expansions():
    cost, T = _cost()
    rng = np.random.default_rng(4)
    X, U = rng.standard_normal((3, T, 6)), rng.standard_normal((3, T, 2))
    cs, approx = evaluate_samples(cost, X, U)
    assert cs.shape == (3, T)
    # Hessian is the sample mean of the per-sample Hessians.
    np.testing.assert_allclose(approx.Cm[:, :6, :6], np.mean([cost.eval(x, u).lxx for x, u in zip(X, U)], 0))
    # At a single sample the expansion reproduces that sample's cost exactly.
    _, one = evaluate_samples(cost, X[:1], U[:1])
    np.testing.assert_allclose(one.evaluate(np.concatenate([X[0], U[0]], 1)), cs[0])


def test_stand_in_cost_is_end_effector_distance():
    ref = np.tile([0.5, 0.0, 0.2], (4, 1))
    cost = StandInEndEffectorCost((2, 3, 4), ref, action_weight=0.0, alpha=1e-12)
    X = np.zeros((4, 7))
    X[:, 2:5] = ref + np.array([0.3, 0.4, 0.0])
    np.testing.assert_allclose(cost.eval(X, np.zeros((4, 4))).l, 0.5, rtol=1e-6)
    with pytest.raises(ValueError, match="indexes state dim"):
        cost.eval(np.zeros((4, 3)), np.zeros((4, 4)))


def test_bad_groups_are_rejected():
    with pytest.raises(ValueError, match="target shape"):
        StateTargetCost({"g": CostGroup((0, 1), np.zeros(3))})
    with pytest.raises(ValueError, match="alpha"):
        CostGroup((0,), np.zeros(1), alpha=0.0)
    with pytest.raises(ValueError, match="at least one group"):
        StateTargetCost({})


def test_final_weighted_cost_scales_only_the_last_step():
    from services.controller.cost import FinalWeightedCost, StateTargetCost, CostGroup

    rng = np.random.default_rng(0)
    base = StateTargetCost({"a": CostGroup((0, 1), rng.standard_normal((5, 2)))}, action_weight=0.1)
    X, U = rng.standard_normal((5, 3)), rng.standard_normal((5, 2))
    plain, heavy = base.eval(X, U), FinalWeightedCost(base, 10.0).eval(X, U)
    for name in ("l", "lx", "lu", "lxx", "luu", "lux"):
        a, b = getattr(plain, name), getattr(heavy, name)
        np.testing.assert_allclose(b[:-1], a[:-1])
        np.testing.assert_allclose(b[-1], 10.0 * a[-1])
    with pytest.raises(ValueError, match="final_weight"):
        FinalWeightedCost(base, 0.0)
