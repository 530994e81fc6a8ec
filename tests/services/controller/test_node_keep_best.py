"""imitate keeps the best policy found: a later update that makes things worse cannot lose it."""

import numpy as np
import pytest

from services.controller import node as node_mod
from services.controller.config import ControllerConfig
from services.controller.node import BestPolicy, imitate
from services.controller.policy import LinearGaussianPolicy
from services.controller.toy import PointMassEnv, reach_cost


def _cfg(**kw):
    return ControllerConfig(**{**dict(rollouts=6, episode_length=10, init_var=(0.5, 0.5), iterations=3, seed=0), **kw})


@pytest.mark.unit
def test_best_policy_keeps_the_lowest_finite_score():
    b = BestPolicy()
    p1, p2, p3 = object(), object(), object()
    assert b.offer(0, p1, 5.0) and not b.offer(1, p2, 7.0) and not b.offer(2, p3, float("nan"))
    assert b.policy is p1 and b.iteration == 0 and b.score == 5.0
    assert b.offer(3, p2, 4.0) and b.policy is p2 and b.iteration == 3


def _sabotage(monkeypatch, at: int):
    """The update number ``at`` (0-based) returns a policy that pushes hard the wrong way."""
    real = node_mod.TrajectoryOptimizer.update
    calls, bad = [], []

    def update(self, policy, samples, cost):
        new, info = real(self, policy, samples, cost)
        calls.append(1)
        if len(calls) - 1 == at:
            new = LinearGaussianPolicy.from_cov(new.K, new.k - 5.0, new.cov)
            bad.append(new)
        return new, info

    monkeypatch.setattr(node_mod.TrajectoryOptimizer, "update", update)
    return bad


@pytest.mark.unit
@pytest.mark.slow
def test_a_bad_last_update_does_not_lose_the_best_policy(monkeypatch):
    cost = reach_cost(2, 10, np.array([0.5, 0.0]))
    bad = _sabotage(monkeypatch, at=2)
    lost = imitate(_cfg(), [PointMassEnv(2)], cost, progress=False, keep_best=False)
    assert lost.best_iteration == -1 and lost.policy is bad[0]  # the sabotaged one
    bad = _sabotage(monkeypatch, at=2)
    kept = imitate(_cfg(), [PointMassEnv(2)], cost, progress=False, keep_best=True)
    assert kept.best_iteration < 3 and kept.policy is not bad[0]
    assert kept.costs[-1] < 0.5 * lost.costs[-1]  # the final rollouts come from the kept policy
    assert kept.costs[-1] <= min(kept.costs[:-1]) * 1.5


@pytest.mark.unit
def test_without_a_bad_update_the_last_policy_is_returned_when_best(monkeypatch):
    cost = reach_cost(2, 10, np.array([0.5, 0.0]))
    res = imitate(_cfg(iterations=2), [PointMassEnv(2)], cost, progress=False)
    assert res.best_iteration in (0, 1, 2) and res.costs.shape == (3,)
    assert res.costs[-1] <= min(res.costs) + 1e-9
