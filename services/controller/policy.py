"""Time-varying linear-Gaussian policy ``u_t = K_t x_t + k_t + eps``, ``eps ~ N(0, cov_t)``.

``chol`` is the lower Cholesky factor (``cov = chol @ chol.T``) and ``inv_cov`` the
precision; both are kept consistent with ``cov`` by the constructors below.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg


def _chol_and_inv(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    try:
        chol = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError as e:
        raise ValueError(f"policy covariance is not positive definite: {e}") from None
    eye = np.broadcast_to(np.eye(cov.shape[-1]), cov.shape)
    inv_l = np.linalg.solve(chol, eye)  # L^-1
    inv_cov = np.einsum("tji,tjk->tik", inv_l, inv_l)
    return chol, inv_cov


@dataclass
class LinearGaussianPolicy:
    K: np.ndarray  # (T, dU, dX)
    k: np.ndarray  # (T, dU)
    cov: np.ndarray  # (T, dU, dU)
    chol: np.ndarray  # (T, dU, dU), lower
    inv_cov: np.ndarray  # (T, dU, dU)

    def __post_init__(self) -> None:
        T, dU, dX = np.shape(self.K)
        for name, want in [
            ("k", (T, dU)),
            ("cov", (T, dU, dU)),
            ("chol", (T, dU, dU)),
            ("inv_cov", (T, dU, dU)),
        ]:
            got = np.shape(getattr(self, name))
            if got != want:
                raise ValueError(f"policy field {name!r} has shape {got}, expected {want}")

    @classmethod
    def from_cov(cls, K: np.ndarray, k: np.ndarray, cov: np.ndarray) -> LinearGaussianPolicy:
        cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
        chol, inv_cov = _chol_and_inv(cov)
        return cls(np.array(K, float), np.array(k, float), cov, chol, inv_cov)

    @property
    def T(self) -> int:
        return self.K.shape[0]

    @property
    def dU(self) -> int:
        return self.K.shape[1]

    @property
    def dX(self) -> int:
        return self.K.shape[2]

    def copy(self) -> LinearGaussianPolicy:
        return LinearGaussianPolicy(
            self.K.copy(), self.k.copy(), self.cov.copy(), self.chol.copy(), self.inv_cov.copy()
        )

    def act(self, t: int, x: np.ndarray, noise: np.ndarray | None = None) -> np.ndarray:
        """Action at step ``t`` for state ``x``; ``noise`` is a standard-normal (dU,) draw."""
        u = self.K[t] @ x + self.k[t]
        if noise is not None:
            u = u + self.chol[t] @ noise
        return u

    def sample(
        self, t: int, x: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """(action, the standard-normal noise that produced it)."""
        noise = rng.standard_normal(self.dU)
        return self.act(t, x, noise), noise

    def entropy(self) -> float:
        """Sum over time of the action entropies (up to the constant term)."""
        return float(np.sum(np.log(np.diagonal(self.chol, axis1=1, axis2=2))))

    def save(self, path: str | Path) -> None:
        np.savez(Path(path), K=self.K, k=self.k, cov=self.cov)

    @classmethod
    def load(cls, path: str | Path) -> LinearGaussianPolicy:
        path = Path(path)
        if not path.exists() and path.with_suffix(".npz").exists():
            path = path.with_suffix(".npz")
        with np.load(path) as data:
            missing = {"K", "k", "cov"} - set(data.files)
            if missing:
                raise ValueError(f"{path} is not a policy file: missing {sorted(missing)}")
            return cls.from_cov(data["K"], data["k"], data["cov"])


def guess_dynamics(
    dX: int, dU: int, action_to_state: dict[int, int] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """A guess ``x' = Fd @ [x; u] + fc`` for initialising the policy.

    The state persists (identity); ``action_to_state`` maps an action dimension to the state
    index it increments (e.g. Δxyz actions onto the end-effector position), others have
    no effect on the guess.
    """
    Fd = np.zeros((dX, dX + dU))
    Fd[:, :dX] = np.eye(dX)
    for a, s in (action_to_state or {}).items():
        if not (0 <= a < dU and 0 <= s < dX):
            raise ValueError(f"action_to_state entry {a}->{s} is out of range (dU={dU}, dX={dX})")
        Fd[s, dX + a] = 1.0
    return Fd, np.zeros(dX)


def init_lqr(
    x0: np.ndarray,
    dU: int,
    T: int,
    init_var: np.ndarray | float,
    dynamics_guess: tuple[np.ndarray, np.ndarray] | None = None,
    stiffness_idx: np.ndarray | list[int] | None = None,
    stiffness: float = 1.0,
    final_weight: float = 1.0,
) -> LinearGaussianPolicy:
    """Initial policy that holds the initial state, as GPS's ``init_lqr``.

    LQR on the guessed dynamics with cost ``0.5 * (sum_i stiffness (x_i - x0_i)^2 / mean(var)
    + sum_j u_j^2 / var_j)`` over the state indices ``stiffness_idx``. With no stiffness
    (the default) or no action effect in the guess, the result is ``K = 0, k = 0, cov =
    diag(init_var)``.
    """
    x0 = np.asarray(x0, float)
    dX = x0.shape[0]
    var = np.broadcast_to(np.asarray(init_var, float), (dU,)).copy()
    if np.any(var <= 0):
        raise ValueError(f"init_var must be positive per action dimension, got {var}")
    Fd, fc = dynamics_guess if dynamics_guess is not None else guess_dynamics(dX, dU)
    if Fd.shape != (dX, dX + dU) or fc.shape != (dX,):
        raise ValueError(f"dynamics_guess shapes {Fd.shape}, {fc.shape} do not match dX={dX}, dU={dU}")
    wx = np.zeros(dX)
    if stiffness_idx is not None:
        wx[np.asarray(stiffness_idx, int)] = stiffness / float(np.mean(var))
    Ltt = np.diag(np.concatenate([wx, 1.0 / var]))
    lt = -Ltt @ np.concatenate([x0, np.zeros(dU)])
    ix, iu = slice(dX), slice(dX, dX + dU)
    K = np.zeros((T, dU, dX))
    k = np.zeros((T, dU))
    cov = np.zeros((T, dU, dU))
    Vxx = np.zeros((dX, dX))
    vx = np.zeros(dX)
    for t in range(T - 1, -1, -1):
        w = final_weight if t == T - 1 else 1.0
        Qtt = w * Ltt + Fd.T @ Vxx @ Fd
        qt = w * lt + Fd.T @ (vx + Vxx @ fc)
        cf = scipy.linalg.cho_factor(Qtt[iu, iu], lower=True)
        cov[t] = scipy.linalg.cho_solve(cf, np.eye(dU))
        K[t] = -scipy.linalg.cho_solve(cf, Qtt[iu, ix])
        k[t] = -scipy.linalg.cho_solve(cf, qt[iu])
        Vxx = Qtt[ix, ix] + Qtt[ix, iu] @ K[t]
        Vxx = 0.5 * (Vxx + Vxx.T)
        vx = qt[ix] + Qtt[ix, iu] @ k[t]
    return LinearGaussianPolicy.from_cov(K, k, cov)


def floor_variance(policy: LinearGaussianPolicy, variance: float) -> LinearGaussianPolicy:
    """The policy with every step's covariance eigenvalues raised to at least ``variance`` (same
    eigenvectors): exploration never collapses below it. A KL-bounded LQR step on a steep cost
    shrank push-direction-change's translation variances to 1e-19 by iteration 4, after which
    PI2's damped covariance (a multiple of it) was singular and the run stopped."""
    w, v = np.linalg.eigh(0.5 * (policy.cov + np.swapaxes(policy.cov, 1, 2)))
    if np.all(w >= variance):
        return policy
    cov = np.einsum("tij,tj,tkj->tik", v, np.maximum(w, variance), v)
    return LinearGaussianPolicy.from_cov(policy.K, policy.k, cov)


def clamp_to_override(
    policy: LinearGaussianPolicy, override: np.ndarray | None, variance: float
) -> LinearGaussianPolicy:
    """Make the policy reproduce ``override`` (T, dU; NaN where the policy acts).

    Overridden entries get ``K = 0``, ``k = override`` and a tiny, uncorrelated variance, so
    the trajectory optimiser's model of the actions matches what the rollouts execute.
    """
    if override is None:
        return policy
    override = np.asarray(override, float)
    if override.shape != (policy.T, policy.dU):
        raise ValueError(
            f"action_override has shape {override.shape}, expected (T, dU) = {(policy.T, policy.dU)}"
        )
    mask = ~np.isnan(override)
    if not mask.any():
        return policy
    K, k, cov = policy.K.copy(), policy.k.copy(), policy.cov.copy()
    K[mask] = 0.0
    k[mask] = override[mask]
    rowcol = mask[:, :, None] | mask[:, None, :]
    cov[rowcol] = 0.0
    t_idx, u_idx = np.nonzero(mask)
    cov[t_idx, u_idx, u_idx] = variance
    return LinearGaussianPolicy.from_cov(K, k, cov)
