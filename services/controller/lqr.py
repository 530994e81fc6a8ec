"""LQR under a per-time-step KL bound to the previous policy (model-based half of PILQR).

Backward pass (per step ``t``, dual variable ``eta_t``): with the Q-function of the raw
quadratic cost and fitted dynamics, the new policy is the minimiser of
``E[Q_t]/eta_t + KL(pi_t || pi_prev_t)``::

    prec_t = Quu/eta_t + P_prev,   K_t = -prec_t^-1 (Qux/eta_t - P_prev K_prev),
    k_t = -prec_t^-1 (qu/eta_t - P_prev k_prev),   cov_t = prec_t^-1

and the value function is that of the new policy's mean. ``eta -> 0`` gives plain LQR.

Two ways to bound the step (``lqr_update(mode=...)``):

- ``"per_step"`` (PILQR, GPS's ``cons_per_step``): one dual per step; all ``eta_t`` are
  searched together by secant steps on ``log KL_t`` against ``log eta_t`` until the expected
  KL at every step (under the new state marginals) matches its bound.
- ``"total"`` (GPS's default LQR): one dual ``eta`` for all steps, found by Brent's method
  (scipy) on ``log eta`` so that the KL summed over the trajectory matches the summed bound.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize

from .cost import QuadraticCostApprox
from .dynamics import LinearDynamics
from .policy import LinearGaussianPolicy

LOG = logging.getLogger(__name__)
_LN10 = float(np.log(10.0))


def forward(policy: LinearGaussianPolicy, dyn: LinearDynamics) -> tuple[np.ndarray, np.ndarray]:
    """State-action marginals: mu (T, dX+dU), sigma (T, dX+dU, dX+dU)."""
    T, dU, dX = policy.K.shape
    mu = np.zeros((T, dX + dU))
    sigma = np.zeros((T, dX + dU, dX + dU))
    mx, sx = dyn.x0mu.copy(), dyn.x0sigma.copy()
    for t in range(T):
        K = policy.K[t]
        KS = K @ sx
        sigma[t, :dX, :dX] = sx
        sigma[t, dX:, :dX] = KS
        sigma[t, :dX, dX:] = KS.T
        sigma[t, dX:, dX:] = KS @ K.T + policy.cov[t]
        mu[t, :dX] = mx
        mu[t, dX:] = K @ mx + policy.k[t]
        if t < T - 1:
            F = dyn.Fm[t]
            mx = F @ mu[t] + dyn.fv[t]
            sx = F @ sigma[t] @ F.T + dyn.cov[t]
            sx = 0.5 * (sx + sx.T)
    return mu, sigma


def kl_per_step(
    new: LinearGaussianPolicy, prev: LinearGaussianPolicy, mu: np.ndarray, sigma: np.ndarray
) -> np.ndarray:
    """E_{x ~ p_new(x_t)} KL(new(u|x) || prev(u|x)) for each step, (T,)."""
    dX, dU = new.dX, new.dU
    P = prev.inv_cov
    dK = prev.K - new.K
    dm = np.einsum("tux,tx->tu", dK, mu[:, :dX]) + (prev.k - new.k)
    logdet_prev = 2 * np.sum(np.log(np.diagonal(prev.chol, axis1=1, axis2=2)), axis=1)
    logdet_new = 2 * np.sum(np.log(np.diagonal(new.chol, axis1=1, axis2=2)), axis=1)
    tr_cov = np.einsum("tij,tji->t", P, new.cov)
    maha = np.einsum("ti,tij,tj->t", dm, P, dm)
    PdK = np.einsum("tij,tjx->tix", P, dK)
    tr_state = np.einsum("tix,tiy,tyx->t", dK, PdK, sigma[:, :dX, :dX])
    kl = 0.5 * (logdet_prev - logdet_new - dU + tr_cov + maha + tr_state)
    return np.maximum(kl, 0.0)


def backward(
    prev: LinearGaussianPolicy,
    dyn: LinearDynamics,
    cost: QuadraticCostApprox,
    eta: np.ndarray,
    max_eta: float = 1e16,
    del0: float = 1e-4,
) -> tuple[LinearGaussianPolicy, np.ndarray]:
    """One backward pass with per-step duals ``eta`` (T,).

    Where ``prec_t`` is not positive definite, ``eta_t`` is raised (geometrically, from
    ``del0``) until it is; the duals actually used are returned.
    """
    T, dU, dX = prev.K.shape
    ix, iu = slice(dX), slice(dX, dX + dU)
    eta = np.array(eta, float, copy=True)
    PK = np.einsum("tij,tjx->tix", prev.inv_cov, prev.K)
    Pk = np.einsum("tij,tj->ti", prev.inv_cov, prev.k)
    K = np.zeros((T, dU, dX))
    k = np.zeros((T, dU))
    cov = np.zeros((T, dU, dU))
    chol = np.zeros((T, dU, dU))
    prec = np.zeros((T, dU, dU))
    Vxx = np.zeros((dX, dX))
    vx = np.zeros(dX)
    eye = np.eye(dU)
    for t in range(T - 1, -1, -1):
        Qtt = cost.Cm[t].copy()
        qt = cost.cv[t].copy()
        if t < T - 1:
            F = dyn.Fm[t]
            Qtt += F.T @ Vxx @ F
            qt += F.T @ (vx + Vxx @ dyn.fv[t])
        Qtt = 0.5 * (Qtt + Qtt.T)
        Quu, Qux, qu = Qtt[iu, iu], Qtt[iu, ix], qt[iu]
        step = del0
        while True:
            pt = Quu / eta[t] + prev.inv_cov[t]
            try:
                L = np.linalg.cholesky(pt)
                break
            except np.linalg.LinAlgError:
                eta[t] = max(2.0 * eta[t], eta[t] + step)
                step *= 2.0
                if eta[t] > max_eta:
                    if not (np.all(np.isfinite(dyn.Fm)) and np.all(np.isfinite(dyn.fv))):
                        raise ValueError("NaNs in the fitted dynamics") from None
                    raise ValueError(
                        f"LQR backward pass: no positive-definite Q_uu at step {t} even for "
                        f"eta={eta[t]:.3g}; check that dynamics and cost are well conditioned"
                    ) from None
        rhs = np.concatenate([eye, (qu / eta[t] - Pk[t])[:, None], Qux / eta[t] - PK[t]], axis=1)
        sol = scipy.linalg.cho_solve((L, True), rhs, check_finite=False)
        cov[t] = sol[:, :dU]
        k[t] = -sol[:, dU]
        K[t] = -sol[:, dU + 1 :]
        prec[t] = pt
        Kt, kt = K[t], k[t]
        QxuK = Qtt[ix, iu] @ Kt
        Vxx = Qtt[ix, ix] + Kt.T @ Quu @ Kt + QxuK + QxuK.T
        Vxx = 0.5 * (Vxx + Vxx.T)
        vx = qt[ix] + Kt.T @ qu + Kt.T @ (Quu @ kt) + Qtt[ix, iu] @ kt
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    try:
        chol = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError as e:  # numerically singular prec^-1
        raise ValueError(f"LQR backward pass produced a singular policy covariance: {e}") from None
    return LinearGaussianPolicy(K, k, cov, chol, prec), eta


@dataclass
class LQRResult:
    policy: LinearGaussianPolicy
    eta: np.ndarray  # (T,)
    kl: np.ndarray  # (T,)
    converged: bool
    iterations: int


def lqr_update(
    prev: LinearGaussianPolicy,
    dyn: LinearDynamics,
    cost: QuadraticCostApprox,
    kl_bound: np.ndarray,
    eta0: np.ndarray | float = 1.0,
    min_eta: float = 1e-8,
    max_eta: float = 1e16,
    tolerance: float = 0.1,
    max_iterations: int = 60,
    mode: str = "per_step",
) -> LQRResult:
    """New policy with ``KL_t ≈ kl_bound_t`` per step (``|KL_t - bound_t| <= tol * bound_t``,
    or ``KL_t < bound_t`` with ``eta_t`` at ``min_eta``, or at the smallest eta for which the
    step's Q_uu term is positive definite, where the bound is inactive).

    Search: all duals move together, each by a secant step on ``log KL_t`` against
    ``log eta_t`` (at most a decade per iteration). Measuring the slope with every dual
    moving accounts for the coupling between steps (later duals change the value function,
    earlier ones the state marginals), which makes per-step brackets go stale. If not
    converged, duals of steps still over their bound are raised until every
    ``KL_t <= (1 + tol) bound_t``.
    """
    T = prev.T
    bound = np.broadcast_to(np.asarray(kl_bound, float), (T,)).copy()
    if np.any(bound <= 0):
        raise ValueError(f"kl_bound must be positive, got min {bound.min()}")
    if mode == "total":
        return _lqr_update_total(prev, dyn, cost, float(bound.sum()), eta0, min_eta, max_eta, tolerance, max_iterations)
    if mode != "per_step":
        raise ValueError(f"mode must be 'per_step' or 'total', got {mode!r}")
    lmin, lmax = np.log(min_eta), np.log(max_eta)
    le = np.clip(np.log(np.broadcast_to(np.asarray(eta0, float), (T,))), lmin, lmax)
    floor = np.full(T, lmin)  # below this eta, Q_uu/eta + P_prev was not positive definite
    prev_le = prev_r = None
    converged = False
    it = 0
    for it in range(1, max_iterations + 1):
        pol, eta_used = backward(prev, dyn, cost, np.exp(le), max_eta=max_eta)
        le_used = np.log(eta_used)
        floor = np.where(le_used > le + 1e-12, np.maximum(floor, le_used), floor)
        le = le_used
        mu, sigma = forward(pol, dyn)
        kl = kl_per_step(pol, prev, mu, sigma)
        con = kl - bound
        ok = (np.abs(con) <= tolerance * bound) | ((con < 0) & (le <= floor + 1e-9))
        if ok.all():
            converged = True
            break
        # Secant step on log KL vs log eta per step (slope measured with all duals moving,
        # so it includes the coupling); -1 until measured, at most a decade per iteration.
        r = np.log(np.maximum(kl, 1e-300)) - np.log(bound)
        slope = np.full(T, -1.0)
        if prev_le is not None:
            dle = le - prev_le
            meas = np.abs(dle) > 1e-6
            sec = np.where(meas, (r - prev_r) / np.where(meas, dle, 1.0), -1.0)
            slope = np.where(meas & (sec < -0.05), np.maximum(sec, -4.0), -1.0)
        step = np.clip(-r / slope, -_LN10, _LN10)
        prev_le, prev_r = le, r
        le = np.where(ok, le, np.clip(le + step, floor, lmax))
    if not converged:
        for _ in range(40):
            over = kl > (1 + tolerance) * bound
            if not over.any():
                break
            le = np.where(over, np.minimum(le + 0.5 * _LN10, lmax), le)
            pol, eta_used = backward(prev, dyn, cost, np.exp(le), max_eta=max_eta)
            le = np.log(eta_used)
            mu, sigma = forward(pol, dyn)
            kl = kl_per_step(pol, prev, mu, sigma)
        LOG.debug("eta search not converged after %d iterations; mean KL %.3g / %.3g", it, kl.mean(), bound.mean())
    return LQRResult(pol, np.exp(le), kl, converged, it)


def _lqr_update_total(
    prev: LinearGaussianPolicy,
    dyn: LinearDynamics,
    cost: QuadraticCostApprox,
    bound: float,
    eta0: np.ndarray | float,
    min_eta: float,
    max_eta: float,
    tolerance: float,
    max_iterations: int,
) -> LQRResult:
    """One dual for the whole trajectory: ``sum_t KL_t`` within ``tolerance`` of ``bound``
    (or below it at the smallest usable eta), GPS's default (``cons_per_step=False``)."""
    T = prev.T
    evals = 0
    cache: dict[float, tuple[LinearGaussianPolicy, float, np.ndarray]] = {}

    def run(le: float) -> tuple[LinearGaussianPolicy, float, np.ndarray]:
        nonlocal evals
        if le in cache:
            return cache[le]
        evals += 1
        pol, eta_used = backward(prev, dyn, cost, np.full(T, np.exp(le)), max_eta=max_eta)
        if np.any(eta_used > np.exp(le) * (1 + 1e-12)):  # one dual: raise it everywhere
            pol, eta_used = backward(prev, dyn, cost, np.full(T, eta_used.max()), max_eta=max_eta)
        mu, sigma = forward(pol, dyn)
        kl = kl_per_step(pol, prev, mu, sigma)
        out = (pol, float(np.log(eta_used.max())), kl)
        cache[le] = out
        return out

    def gap(le: float) -> float:  # decreasing in log eta
        return float(np.log(max(run(le)[2].sum(), 1e-300)) - np.log(bound))

    def ok(le: float) -> bool:
        kl = run(le)[2].sum()
        return abs(kl - bound) <= tolerance * bound

    lmin, lmax = float(np.log(min_eta)), float(np.log(max_eta))
    le0 = float(np.clip(np.log(np.max(np.asarray(eta0, float))), lmin, lmax))
    # The smallest usable dual: below it Q_uu/eta + P_prev is not positive definite.
    floor = run(lmin)[1]
    le0 = max(le0, floor)
    if gap(floor) <= 0:  # the bound is inactive even for the smallest dual
        pol, le, kl = run(floor)
        return LQRResult(pol, np.full(T, np.exp(le)), kl, True, evals)
    # Bracket the root in decades from le0, then Brent.
    lo, hi = le0, le0
    if gap(le0) > 0:
        while gap(hi) > 0 and hi < lmax:
            lo, hi = hi, min(hi + _LN10, lmax)
    else:
        while gap(lo) < 0 and lo > floor:
            hi, lo = lo, max(lo - _LN10, floor)
    le = hi
    if gap(lo) * gap(hi) < 0 and not (ok(lo) or ok(hi)):
        le = scipy.optimize.brentq(gap, lo, hi, xtol=1e-4, rtol=1e-8, maxiter=max_iterations)
    elif ok(lo):
        le = lo
    pol, le_used, kl = run(le)
    converged = abs(kl.sum() - bound) <= tolerance * bound or kl.sum() < bound
    if kl.sum() > (1 + tolerance) * bound:  # brentq's point landed just over: take the safe end
        pol, le_used, kl = run(hi)
        converged = kl.sum() <= (1 + tolerance) * bound
    return LQRResult(pol, np.full(T, np.exp(le_used)), kl, converged, evals)


def estimate_cost(
    policy: LinearGaussianPolicy, dyn: LinearDynamics, cost: QuadraticCostApprox
) -> np.ndarray:
    """Expected cost per step (T,) under the linear-Gaussian model (Laplace estimate)."""
    mu, sigma = forward(policy, dyn)
    return (
        cost.cc
        + 0.5 * np.einsum("tij,tji->t", sigma, cost.Cm)
        + 0.5 * np.einsum("ti,tij,tj->t", mu, cost.Cm, mu)
        + np.einsum("ti,ti->t", mu, cost.cv)
    )


def approximated_cost(
    noise: np.ndarray, policy: LinearGaussianPolicy, dyn: LinearDynamics, cost: QuadraticCostApprox
) -> np.ndarray:
    """The model's cost (N, T) of each sample's noise sequence (N, T, dU) under ``policy``.

    Each sample's noise is replayed through the mean fitted dynamics from ``x0mu`` and the
    quadratic cost approximation is evaluated on the result (GPS's ``approximated_cost``).
    """
    N, T, dU = noise.shape
    dX = policy.dX
    Y = np.zeros((N, T, dX + dU))
    x = np.broadcast_to(dyn.x0mu, (N, dX)).copy()
    for t in range(T):
        u = x @ policy.K[t].T + policy.k[t] + noise[:, t] @ policy.chol[t].T
        Y[:, t, :dX], Y[:, t, dX:] = x, u
        if t < T - 1:
            x = Y[:, t] @ dyn.Fm[t].T + dyn.fv[t]
    return cost.evaluate(Y)
