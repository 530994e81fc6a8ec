"""Costs on the state (and action) of a rollout, and their quadratic approximation.

The VEG graph cost is a weighted sum of norms of differences between the imitator's and the
demonstrator's node offsets. Once the graph service puts those offsets into the state,
that is ``StateTargetCost``: per named group of state indices, ``weight`` times a smoothed
l1-l2 norm (GPS's ``evall1l2term``) of ``x[idx] - target_t``, plus a small action penalty.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from common.costs import Cost, CostDerivs  # noqa: F401 - re-exported: the interface the graph's costs share


def _as_2d_target(target: np.ndarray, n: int, name: str) -> np.ndarray:
    target = np.asarray(target, float)
    if target.ndim == 1:
        target = target[None]
    if target.ndim != 2 or target.shape[1] != n:
        raise ValueError(f"cost group {name!r}: target shape {target.shape} does not fit {n} indices")
    return target


@dataclass(frozen=True)
class CostGroup:
    """``weight * (0.5 * l2 * |d|^2 + l1 * sqrt(alpha + |d|^2))`` with ``d = x[idx] - target_t``.

    ``target`` is (T, len(idx)) or (len(idx),) for a constant target; ``time_weights`` (T,)
    scales the term per step (e.g. to weight the final step).
    """

    idx: tuple[int, ...]
    target: np.ndarray
    weight: float = 1.0
    l1: float = 1.0
    l2: float = 0.0
    alpha: float = 1e-4
    time_weights: np.ndarray | None = None

    def __post_init__(self) -> None:
        if len(self.idx) == 0:
            raise ValueError("cost group has no state indices")
        if self.l1 < 0 or self.l2 < 0 or self.alpha <= 0 or self.weight < 0:
            raise ValueError(
                f"cost group needs weight, l1, l2 >= 0 and alpha > 0 "
                f"(got weight={self.weight}, l1={self.l1}, l2={self.l2}, alpha={self.alpha})"
            )


@dataclass
class StateTargetCost:
    """Sum over named groups of smoothed l1-l2 norms to per-step targets, plus action penalty.

    ``action_weight`` (scalar or (dU,)) adds ``0.5 * sum_j w_j u_j^2``.
    """

    groups: Mapping[str, CostGroup]
    action_weight: float | np.ndarray = 1e-3
    _targets: dict[str, np.ndarray] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.groups:
            raise ValueError("StateTargetCost needs at least one group")
        self._targets = {
            name: _as_2d_target(g.target, len(g.idx), name) for name, g in self.groups.items()
        }

    def eval(self, X: np.ndarray, U: np.ndarray) -> CostDerivs:
        T, dX = X.shape
        dU = U.shape[1]
        out = CostDerivs.zeros(T, dX, dU)
        for name, g in self.groups.items():
            idx = np.asarray(g.idx, int)
            if idx.max() >= dX:
                raise ValueError(f"cost group {name!r} indexes state dim {idx.max()} but dX={dX}")
            tgt = self._targets[name]
            if tgt.shape[0] not in (1, T):
                raise ValueError(f"cost group {name!r}: target has {tgt.shape[0]} steps, rollout {T}")
            d = X[:, idx] - tgt
            r2 = np.sum(d * d, axis=1)
            s = np.sqrt(g.alpha + r2)
            tw = np.ones(T) if g.time_weights is None else np.asarray(g.time_weights, float)
            if tw.shape != (T,):
                raise ValueError(f"cost group {name!r}: time_weights shape {tw.shape} != ({T},)")
            w = g.weight * tw
            out.l += w * (0.5 * g.l2 * r2 + g.l1 * s)
            out.lx[:, idx] += (w * (g.l2 + g.l1 / s))[:, None] * d
            n = len(idx)
            hess = (g.l2 + g.l1 / s)[:, None, None] * np.eye(n) - (g.l1 / s**3)[:, None, None] * (
                d[:, :, None] * d[:, None, :]
            )
            out.lxx[:, idx[:, None], idx[None, :]] += w[:, None, None] * hess
        wu = np.broadcast_to(np.asarray(self.action_weight, float), (dU,))
        out.l += 0.5 * np.sum(wu * U * U, axis=1)
        out.lu += wu * U
        out.luu += np.diag(wu)
        return out


class FinalWeightedCost:
    """``cost`` with its last step (cost and derivatives) multiplied by ``final_weight``: GPS's
    final-step emphasis (``wp_final_multiplier``), so that where the episode ends counts more
    than any one step on the way. Keeps any extra fields of the wrapped cost's result."""

    def __init__(self, cost: Cost, final_weight: float) -> None:
        if not (np.isfinite(final_weight) and final_weight > 0):
            raise ValueError(f"final_weight {final_weight}: must be a positive number")
        self.cost, self.final_weight = cost, float(final_weight)

    def eval(self, X: np.ndarray, U: np.ndarray) -> CostDerivs:
        c = self.cost.eval(X, U)
        for name in ("l", "lx", "lu", "lxx", "luu", "lux"):
            getattr(c, name)[-1] *= self.final_weight
        return c


class StandInEndEffectorCost:
    """FOR TESTING THE ROLLOUT LOOP ONLY, until the graph service exists.

    Cost of the robot's own end-effector position (state indices ``ee_idx``) against a
    reference path (T, 3): no object, no graph, so it says nothing about imitation quality.
    """

    def __init__(
        self,
        ee_idx: tuple[int, ...] | list[int],
        reference: np.ndarray,
        weight: float = 1.0,
        action_weight: float = 1e-3,
        l1: float = 1.0,
        l2: float = 0.0,
        alpha: float = 1e-4,
    ) -> None:
        self._cost = StateTargetCost(
            {"end_effector": CostGroup(tuple(ee_idx), np.asarray(reference, float), weight, l1, l2, alpha)},
            action_weight,
        )

    def eval(self, X: np.ndarray, U: np.ndarray) -> CostDerivs:
        return self._cost.eval(X, U)


@dataclass
class QuadraticCost:
    """``0.5 (x - x*_t)^T Q_t (x - x*_t) + 0.5 u^T R u``; exact for LQR tests."""

    Q: np.ndarray  # (dX, dX) or (T, dX, dX)
    R: np.ndarray  # (dU, dU)
    target: np.ndarray  # (dX,) or (T, dX)

    def eval(self, X: np.ndarray, U: np.ndarray) -> CostDerivs:
        T, dX = X.shape
        dU = U.shape[1]
        Q = np.broadcast_to(self.Q, (T, dX, dX))
        d = X - np.broadcast_to(self.target, (T, dX))
        Qd = np.einsum("tij,tj->ti", Q, d)
        RU = U @ self.R.T
        return CostDerivs(
            l=0.5 * np.sum(d * Qd, 1) + 0.5 * np.sum(U * RU, 1),
            lx=Qd,
            lu=RU,
            lxx=np.array(Q),
            luu=np.broadcast_to(self.R, (T, dU, dU)).copy(),
            lux=np.zeros((T, dU, dX)),
        )


@dataclass
class QuadraticCostApprox:
    """Cost ≈ cc_t + cv_t·y + 0.5 y^T Cm_t y with y = [x; u], in absolute coordinates."""

    Cm: np.ndarray  # (T, dX+dU, dX+dU)
    cv: np.ndarray  # (T, dX+dU)
    cc: np.ndarray  # (T,)

    def evaluate(self, Y: np.ndarray) -> np.ndarray:
        """Approximate cost of points Y (..., T, dX+dU) -> (..., T)."""
        return self.cc + np.einsum("...ti,ti->...t", Y, self.cv) + 0.5 * np.einsum(
            "...ti,tij,...tj->...t", Y, self.Cm, Y
        )


def evaluate_samples(
    cost: Cost, X: np.ndarray, U: np.ndarray
) -> tuple[np.ndarray, QuadraticCostApprox]:
    """Sampled costs (N, T) and the quadratic approximation averaged over samples.

    Each sample's second-order expansion around its own trajectory is re-expressed about
    the origin, then the coefficients are averaged (as GPS's ``_eval_cost``).
    """
    N, T, dX = X.shape
    dU = U.shape[2]
    D = dX + dU
    cs = np.zeros((N, T))
    Cm = np.zeros((N, T, D, D))
    cv = np.zeros((N, T, D))
    for n in range(N):
        c = cost.eval(X[n], U[n])
        cs[n] = c.l
        cv[n] = np.concatenate([c.lx, c.lu], axis=1)
        Cm[n, :, :dX, :dX] = c.lxx
        Cm[n, :, dX:, dX:] = c.luu
        Cm[n, :, dX:, :dX] = c.lux
        Cm[n, :, :dX, dX:] = np.swapaxes(c.lux, 1, 2)
    if not np.all(np.isfinite(cs)):
        raise ValueError("cost returned non-finite values")
    Y = np.concatenate([X, U], axis=2)
    HY = np.einsum("ntij,ntj->nti", Cm, Y)
    cc = cs - np.sum(cv * Y, axis=2) + 0.5 * np.sum(Y * HY, axis=2)
    cv_abs = cv - HY
    approx = QuadraticCostApprox(Cm.mean(0), cv_abs.mean(0), cc.mean(0))
    approx.Cm = 0.5 * (approx.Cm + np.swapaxes(approx.Cm, 1, 2))
    return cs, approx
