"""Time-varying linear-Gaussian dynamics fitted per step under a GMM prior.

``x_{t+1} ~ N(Fm_t [x_t; u_t] + fv_t, cov_t)``. Each step is a MAP fit of the joint
Gaussian over ``(x_t, u_t, x_{t+1})`` under a normal-inverse-Wishart prior whose mean and
scatter come from a GMM fitted on the transitions of recent rollouts (Levine, Finn et al.
2016, appendix A.3; GPS's DynamicsLRPrior + DynamicsPriorGMM). With few rollouts per
iteration the prior, which pools over all time steps and past iterations, is what makes the
per-step regression well posed.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass
class LinearDynamics:
    Fm: np.ndarray  # (T, dX, dX+dU); the last step is unused (zero)
    fv: np.ndarray  # (T, dX)
    cov: np.ndarray  # (T, dX, dX)
    x0mu: np.ndarray  # (dX,)
    x0sigma: np.ndarray  # (dX, dX)

    @property
    def T(self) -> int:
        return self.Fm.shape[0]

    @property
    def dX(self) -> int:
        return self.Fm.shape[1]

    @property
    def dU(self) -> int:
        return self.Fm.shape[2] - self.Fm.shape[1]

    @classmethod
    def time_invariant(
        cls,
        A: np.ndarray,
        B: np.ndarray,
        c: np.ndarray,
        T: int,
        x0mu: np.ndarray,
        noise_cov: np.ndarray | None = None,
        x0sigma: np.ndarray | None = None,
    ) -> LinearDynamics:
        dX = A.shape[0]
        F = np.concatenate([A, B], axis=1)
        return cls(
            Fm=np.repeat(F[None], T, axis=0),
            fv=np.repeat(np.asarray(c, float)[None], T, axis=0),
            cov=np.repeat((np.zeros((dX, dX)) if noise_cov is None else noise_cov)[None], T, axis=0),
            x0mu=np.asarray(x0mu, float),
            x0sigma=np.zeros((dX, dX)) if x0sigma is None else np.asarray(x0sigma, float),
        )


class GMMPrior:
    """GMM over ``[x_t, u_t, x_{t+1}]`` of the last ``max_samples`` rollouts."""

    def __init__(
        self,
        max_clusters: int = 20,
        min_samples_per_cluster: int = 20,
        max_samples: int = 20,
        strength: float = 1.0,
        seed: int = 0,
        max_em_iterations: int = 100,
    ) -> None:
        self.max_clusters = max_clusters
        self.min_samples_per_cluster = min_samples_per_cluster
        self.max_samples = max_samples
        self.strength = strength
        self.seed = seed
        self.max_em_iterations = max_em_iterations
        self.X: np.ndarray | None = None
        self.U: np.ndarray | None = None
        self.gmm: Any = None  # sklearn's GaussianMixture once fitted
        self.n_points = 0

    def update(self, X: np.ndarray, U: np.ndarray) -> None:
        """Add rollouts ``X`` (N, T, dX), ``U`` (N, T, dU) and refit the GMM."""
        if self.X is not None and self.X.shape[1:] != X.shape[1:]:
            raise ValueError(f"rollout shape {X.shape[1:]} differs from earlier {self.X.shape[1:]}")
        self.X = X if self.X is None else np.concatenate([self.X, X])[-self.max_samples :]
        self.U = U if self.U is None else np.concatenate([self.U, U])[-self.max_samples :]
        pts = transitions(self.X, self.U).reshape(-1, 2 * X.shape[2] + U.shape[2])
        n_comp = int(max(2, min(self.max_clusters, len(pts) // self.min_samples_per_cluster)))
        n_comp = min(n_comp, len(pts))
        from sklearn.exceptions import ConvergenceWarning  # lazily: sklearn costs ~0.5 s to import
        from sklearn.mixture import GaussianMixture

        if self.gmm is None or self.gmm.n_components != n_comp:
            self.gmm = GaussianMixture(
                n_components=n_comp,
                covariance_type="full",
                reg_covar=1e-6,
                max_iter=self.max_em_iterations,
                warm_start=True,
                random_state=self.seed,
            )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            self.gmm.fit(pts)
        self.n_points = len(pts)

    def eval(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        """NIW prior (mu0 (S, D), Phi (S, D, D), m, n0) for S sets of query points (S, N, D).

        Cluster weights are the query points' mean responsibilities; mu0/Phi are the moments
        of the weighted mixture, Phi scaled by m (GPS's normalisation: m = strength,
        n0 = strength * (P - 2 - D) / P for P GMM training points).
        """
        if self.gmm is None:
            raise RuntimeError("GMMPrior.eval before any update")
        S, N, D = pts.shape
        resp = self.gmm.predict_proba(pts.reshape(S * N, D)).reshape(S, N, -1).mean(axis=1)
        means, covs = self.gmm.means_, self.gmm.covariances_
        mu0 = resp @ means
        diff = means[None] - mu0[:, None]  # (S, K, D)
        Phi = np.einsum("sk,kij->sij", resp, covs) + np.einsum("sk,ski,skj->sij", resp, diff, diff)
        m = self.strength
        n0 = self.strength * (self.n_points - 2 - D) / self.n_points
        return mu0, Phi * m, m, n0

    def initial_state(self) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Prior on x0 from the stored rollouts: (mu0, Phi, m, n0)."""
        assert self.X is not None
        x0 = self.X[:, 0]
        m = n0 = x0.shape[1] * self.strength
        return x0.mean(0), np.diag(x0.var(0)) * m, m, n0


def transitions(X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """(N, T-1, dX+dU+dX) stacked ``[x_t, u_t, x_{t+1}]``."""
    return np.concatenate([X[:, :-1], U[:, :-1], X[:, 1:]], axis=2)


def fit_dynamics(
    X: np.ndarray,
    U: np.ndarray,
    prior: GMMPrior | None,
    regularization: float = 1e-6,
    initial_state_var: float = 1e-6,
) -> LinearDynamics:
    """Fit per-step linear-Gaussian dynamics to rollouts (N, T, dX), (N, T, dU).

    ``prior`` must already contain these rollouts (call ``prior.update`` first); with
    ``None`` the fit is plain per-step least squares (needs N > dX + dU to be well posed).
    """
    if X.ndim != 3 or U.ndim != 3 or X.shape[:2] != U.shape[:2]:
        raise ValueError(f"X {X.shape} and U {U.shape} must be (N, T, dX) and (N, T, dU)")
    N, T, dX = X.shape
    dU = U.shape[2]
    if N < 2:
        raise ValueError("cannot fit dynamics on fewer than 2 rollouts")
    dXU = dX + dU
    pts = np.swapaxes(transitions(X, U), 0, 1)  # (T-1, N, D)
    mun = pts.mean(axis=1)
    diff = pts - mun[:, None]
    empsig = np.einsum("sni,snj->sij", diff, diff) / N
    if prior is not None and prior.strength > 0:
        mu0, Phi, m, n0 = prior.eval(pts)
        dm = mun - mu0
        sigma = (N * empsig + Phi + (N * m) / (N + m) * np.einsum("si,sj->sij", dm, dm)) / (N + n0)
    else:
        sigma = empsig
    sigma = 0.5 * (sigma + np.swapaxes(sigma, 1, 2))
    idx = np.arange(dXU)
    sigma[:, idx, idx] += regularization
    # Condition the joint Gaussian on (x_t, u_t).
    Fm_t = np.swapaxes(np.linalg.solve(sigma[:, :dXU, :dXU], sigma[:, :dXU, dXU:]), 1, 2)
    fv_t = mun[:, dXU:] - np.einsum("sij,sj->si", Fm_t, mun[:, :dXU])
    cov_t = sigma[:, dXU:, dXU:] - np.einsum("sij,sjk,slk->sil", Fm_t, sigma[:, :dXU, :dXU], Fm_t)
    cov_t = 0.5 * (cov_t + np.swapaxes(cov_t, 1, 2))

    Fm = np.zeros((T, dX, dXU))
    fv = np.zeros((T, dX))
    cov = np.zeros((T, dX, dX))
    Fm[:-1], fv[:-1], cov[:-1] = Fm_t, fv_t, cov_t

    x0 = X[:, 0]
    x0mu = x0.mean(0)
    x0sigma = np.diag(np.maximum(x0.var(0), initial_state_var))
    if prior is not None and prior.strength > 0 and prior.X is not None:
        mu0, Phi0, m0, n00 = prior.initial_state()
        d0 = x0mu - mu0
        x0sigma = x0sigma + Phi0 + (N * m0) / (N + m0) * np.outer(d0, d0) / (N + n00)
    return LinearDynamics(Fm, fv, cov, x0mu, x0sigma)
