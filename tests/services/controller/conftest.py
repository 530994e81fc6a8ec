import numpy as np
import pytest

from services.controller.cost import QuadraticCost, evaluate_samples
from services.controller.dynamics import LinearDynamics
from services.controller.policy import LinearGaussianPolicy


class LinearQuadratic:
    """A random stable linear system with a quadratic tracking cost."""

    def __init__(self, seed: int = 0, dX: int = 4, dU: int = 2, T: int = 12) -> None:
        rng = np.random.default_rng(seed)
        self.dX, self.dU, self.T = dX, dU, T
        A = np.eye(dX) + 0.1 * rng.standard_normal((dX, dX))
        self.A = A / max(1.0, np.max(np.abs(np.linalg.eigvals(A))) / 0.98)
        self.B = rng.standard_normal((dX, dU))
        self.c = 0.1 * rng.standard_normal(dX)
        M = rng.standard_normal((dX, dX))
        self.Q = M @ M.T / dX + 0.1 * np.eye(dX)
        self.R = 0.5 * np.eye(dU)
        self.target = rng.standard_normal((T, dX))
        self.x0 = rng.standard_normal(dX)
        self.cost = QuadraticCost(self.Q, self.R, self.target)
        self.dyn = LinearDynamics.time_invariant(
            self.A, self.B, self.c, T, self.x0, noise_cov=1e-3 * np.eye(dX), x0sigma=1e-2 * np.eye(dX)
        )
        # Any trajectories give the exact quadratic (the cost is quadratic).
        X = rng.standard_normal((3, T, dX))
        U = rng.standard_normal((3, T, dU))
        _, self.approx = evaluate_samples(self.cost, X, U)
        self.prev = LinearGaussianPolicy.from_cov(
            0.1 * rng.standard_normal((T, dU, dX)),
            0.1 * rng.standard_normal((T, dU)),
            np.repeat(0.5 * np.eye(dU)[None], T, axis=0),
        )

    def riccati(self) -> tuple[np.ndarray, np.ndarray]:
        """Finite-horizon discrete Riccati on the affine-augmented state z = [x; 1]."""
        dX, dU, T = self.dX, self.dU, self.T
        Ab = np.zeros((dX + 1, dX + 1))
        Ab[:dX, :dX], Ab[:dX, dX], Ab[dX, dX] = self.A, self.c, 1.0
        Bb = np.vstack([self.B, np.zeros((1, dU))])
        P = np.zeros((dX + 1, dX + 1))
        K = np.zeros((T, dU, dX))
        k = np.zeros((T, dU))
        for t in range(T - 1, -1, -1):
            xt = self.target[t]
            # 0.5 (x - xt)^T Q (x - xt) as 0.5 z^T Qb z
            Qb = np.zeros((dX + 1, dX + 1))
            Qb[:dX, :dX] = self.Q
            Qb[:dX, dX] = Qb[dX, :dX] = -self.Q @ xt
            Qb[dX, dX] = xt @ self.Q @ xt
            if t == T - 1:
                S, Kb = self.R, np.zeros((dU, dX + 1))
                Pn = Qb
            else:
                S = self.R + Bb.T @ P @ Bb
                Kb = -np.linalg.solve(S, Bb.T @ P @ Ab)
                Pn = Qb + Ab.T @ P @ Ab + Ab.T @ P @ Bb @ Kb
            K[t], k[t] = Kb[:, :dX], Kb[:, dX]
            P = 0.5 * (Pn + Pn.T)
        return K, k


@pytest.fixture
def lq() -> LinearQuadratic:
    return LinearQuadratic()
