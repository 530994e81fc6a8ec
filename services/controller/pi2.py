"""PI2 update of the feedforward terms and covariances (model-free half of PILQR).

Per step ``t`` the samples are re-weighted by ``softmax(-S_t / eta_t)`` of their cost-to-go
``S_t``, normalised over the samples to [0, 1] (``(S - min) / (max - min + 1e-5)``, as GPS's
TrajOptPI2); the temperature ``eta_t`` is the minimiser of the REPS dual
``g(eta) = eta*eps + eta*log mean exp(-S/eta)`` for the KL threshold ``eps`` (Theodorou et
al. 2010; Peters et al. 2010). The normalisation is what lets PILQR solve the temperatures on
the full cost and weight the residual cost with them: in absolute units the residual's spread
(often many times the full cost's) turned the weights one-hot, the weighted scatter to zero and
the damped covariance a millionth of the old one in one iteration, at every step. The new mean is the weighted mean of the samples' feedforward
actions and the new covariance their weighted scatter, optionally damped as a power
``1/damping`` of a scalar multiple of the old covariance (Chebotar et al. 2017).
"""

from __future__ import annotations

import numpy as np
import scipy.optimize


def cost_to_go(costs: np.ndarray) -> np.ndarray:
    """(N, T) -> (N, T) sums of the costs from each step to the end."""
    return np.flip(np.cumsum(np.flip(costs, axis=1), axis=1), axis=1)


SPREAD_FLOOR = 1e-5  # added to a step's cost-to-go spread before normalising (GPS's)


def normalized(ctg: np.ndarray) -> np.ndarray:
    """(N, T) cost-to-go -> per step in [0, 1): ``(S - min) / (max - min + SPREAD_FLOOR)``."""
    lo = ctg.min(axis=0)
    return (ctg - lo) / (ctg.max(axis=0) - lo + SPREAD_FLOOR)


def _weights(ctg: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """Softmax of -normalized(ctg)/eta over samples, per step: (N, T)."""
    z = -normalized(ctg) / eta
    w = np.exp(z - z.max(axis=0))
    return w / w.sum(axis=0)


def _weight_kl(c: np.ndarray, log_eta: float) -> float:
    """KL(softmax(-c/eta) || uniform) for one step's costs ``c`` (N,) >= 0."""
    z = -c / np.exp(log_eta)
    z = z - z.max()
    w = np.exp(z)
    se = w.sum()
    return float(np.dot(w, z) / se - np.log(se) + np.log(c.size))


def solve_temperatures(ctg: np.ndarray, kl_threshold: float, min_temperature: float) -> np.ndarray:
    """Per-step temperatures (T,) on the normalised cost-to-go (:func:`normalized`: units of the
    step's spread), each step's REPS dual ``g(eta) = eta*eps + eta*log mean exp(-S/eta)``
    minimised on its own, as GPS's TrajOptPI2, so no step's accuracy depends on the cost scale
    of the others. The dual is convex with ``g'(eta) = eps - KL(w_eta || uniform)``; its
    minimiser is the root of that (Brent's method on log eta, scipy), or ``min_temperature``
    where even the sharpest weighting stays below the threshold."""
    N, T = ctg.shape
    c = normalized(ctg)  # >= 0, min 0: the dual shifts by a constant only
    lo = float(np.log(min_temperature))
    out = np.full(T, min_temperature)
    for t in range(T):
        ct = c[:, t]
        spread = ct.max()
        if spread <= 0:  # all samples equal: any temperature gives uniform weights
            continue

        def gap(le: float) -> float:
            return _weight_kl(ct, le) - kl_threshold  # decreasing in log eta

        if gap(lo) <= 0:
            continue
        hi = max(lo, float(np.log(spread))) + 1.0
        while gap(hi) > 0:
            hi += 2.0
        out[t] = np.exp(scipy.optimize.brentq(gap, lo, hi, xtol=1e-10, rtol=1e-10))
    return out


def pi2_update(
    samples: np.ndarray,
    costs: np.ndarray,
    cov_old: np.ndarray,
    temperatures: np.ndarray | None = None,
    kl_threshold: float = 1.0,
    min_temperature: float = 1e-3,
    covariance_damping: float = 2.0,
    temperature_costs: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """New feedforward means (T, dU) and covariances (T, dU, dU), and the temperatures used.

    ``samples`` (N, T, dU) are the feedforward actions, ``costs`` (N, T) the per-step costs
    that weight them. Temperatures come from ``temperatures`` if given, else from the KL
    dual on ``temperature_costs`` (default ``costs``) cost-to-go.
    """
    N, T, dU = samples.shape
    if costs.shape != (N, T):
        raise ValueError(f"costs shape {costs.shape} != (N, T) = {(N, T)}")
    ctg = cost_to_go(costs)
    if temperatures is None:
        tc = costs if temperature_costs is None else temperature_costs
        temperatures = solve_temperatures(cost_to_go(tc), kl_threshold, min_temperature)
    eta = np.array(np.broadcast_to(temperatures, (T,)), float)
    for _ in range(60):
        w = _weights(ctg, eta)
        mean = np.einsum("nt,ntu->tu", w, samples)
        d = samples - mean
        cov = np.einsum("nt,nti,ntj->tij", w, d, d)
        if covariance_damping > 0:
            inv_old = np.linalg.inv(cov_old)
            mult = np.einsum("tij,tji->t", inv_old, cov) / dU
            mult = np.maximum(mult, 1e-12) ** (1.0 / covariance_damping)
            cov = mult[:, None, None] * cov_old
        cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
        eig_min = np.linalg.eigvalsh(cov)[:, 0]
        bad = eig_min <= 1e-12 * np.maximum(np.trace(cov, axis1=1, axis2=2), 1e-300)
        if not bad.any():
            return mean, cov, eta
        # Too peaked a weighting for a non-singular covariance: flatten it at those steps.
        eta = np.where(bad, eta * 2.0, eta)
    raise ValueError(
        f"PI2: covariance stays singular at steps {np.nonzero(bad)[0].tolist()} "
        f"(N={N} samples for dU={dU}; use covariance damping or more rollouts)"
    )
