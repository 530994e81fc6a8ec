"""Nonlinear toy systems for tests and benchmarks (implement ``RolloutEnv``).

``PointMassEnv(wall_x=..., wall_axis=i)`` adds a rigid wall at ``p[i] = wall_x`` (inelastic contact: the
mass stops there): a discontinuity in the dynamics that a fitted linear model gets wrong
whenever samples straddle it, the case PILQR's residual PI2 targets.

``PointMassEnv``: a point mass in ``dim`` dimensions pushed by the action (a force), with
Coulomb (smoothed: ``mu * tanh(v / v0)``) and viscous friction, integrated with substeps.
Near zero velocity the Coulomb term makes the response to small forces strongly
nonlinear, which is what separates PILQR from plain LQR on a fitted linear model.
``PaddedEnv`` appends extra, weakly coupled state dimensions (a stable linear filter of the
physical state plus noise) to bring ``dX`` up to a given size for speed benchmarks.
"""

from __future__ import annotations

import numpy as np

from .cost import CostGroup, StateTargetCost


class PointMassEnv:
    def __init__(
        self,
        dim: int = 2,
        dt: float = 0.1,
        substeps: int = 5,
        mass: float = 1.0,
        coulomb: float = 1.0,
        v0: float = 0.05,
        viscous: float = 0.5,
        start: np.ndarray | None = None,
        start_noise: float = 0.01,
        process_noise: float = 0.005,
        max_force: float | None = None,
        mud_center: np.ndarray | None = None,
        mud_radius: float = 0.2,
        mud_friction: float = 0.0,
        wall_x: float | None = None,
        wall_axis: int = 0,
    ) -> None:
        self.dim = dim
        self.dt = dt
        self.substeps = substeps
        self.mass = mass
        self.coulomb = coulomb
        self.v0 = v0
        self.viscous = viscous
        self.start = np.zeros(dim) if start is None else np.asarray(start, float)
        self.start_noise = start_noise
        self.process_noise = process_noise
        self.max_force = max_force
        self.mud_center = None if mud_center is None else np.asarray(mud_center, float)
        self.mud_radius = mud_radius
        self.mud_friction = mud_friction
        self.wall_x = wall_x
        self.wall_axis = wall_axis
        if not 0 <= wall_axis < dim:
            raise ValueError(f"PointMassEnv: wall_axis {wall_axis} out of range for dim {dim}")
        self._rng = np.random.default_rng(0)
        self._x = np.zeros(2 * dim)

    @property
    def dX(self) -> int:
        return 2 * self.dim

    @property
    def dU(self) -> int:
        return self.dim

    def reset(self, seed: int) -> np.ndarray:
        self._rng = np.random.default_rng(seed)
        p = self.start + self.start_noise * self._rng.standard_normal(self.dim)
        self._x = np.concatenate([p, np.zeros(self.dim)])
        return self._x.copy()

    def step(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, float)
        if u.shape != (self.dim,):
            raise ValueError(f"PointMassEnv.step: action shape {u.shape}, expected ({self.dim},)")
        if self.max_force is not None:
            u = np.clip(u, -self.max_force, self.max_force)
        p, v = self._x[: self.dim].copy(), self._x[self.dim :].copy()
        h = self.dt / self.substeps
        for _ in range(self.substeps):
            mu = self.coulomb
            if self.mud_center is not None and self.mud_friction > 0:
                r = np.linalg.norm(p - self.mud_center)
                mu = mu + self.mud_friction / (1.0 + np.exp((r - self.mud_radius) / 0.02))
            f = u - self.viscous * v - mu * np.tanh(v / self.v0)
            v = v + h * f / self.mass
            p = p + h * v
            a = self.wall_axis
            if self.wall_x is not None and p[a] > self.wall_x:  # inelastic contact
                p[a] = self.wall_x
                v[a] = min(v[a], 0.0)
        v = v + self.process_noise * self._rng.standard_normal(self.dim)
        self._x = np.concatenate([p, v])
        return self._x.copy()


class PaddedEnv:
    """``env``'s state followed by ``pad`` filter dimensions: z' = 0.8 z + W x + noise."""

    def __init__(self, env: PointMassEnv, dX: int, noise: float = 1e-3, seed: int = 0) -> None:
        base = env.dX
        if dX < base:
            raise ValueError(f"PaddedEnv: dX={dX} is below the wrapped env's {base}")
        self.env = env
        self.pad = dX - base
        self.noise = noise
        self.W = 0.1 * np.random.default_rng(seed).standard_normal((self.pad, base))
        self._z = np.zeros(self.pad)
        self._rng = np.random.default_rng(seed)

    @property
    def dX(self) -> int:
        return self.env.dX + self.pad

    @property
    def dU(self) -> int:
        return self.env.dU

    def reset(self, seed: int) -> np.ndarray:
        x = self.env.reset(seed)
        self._rng = np.random.default_rng(seed + 1)
        self._z = self.W @ x
        return np.concatenate([x, self._z])

    def step(self, u: np.ndarray) -> np.ndarray:
        x = self.env.step(u)
        self._z = 0.8 * self._z + self.W @ x + self.noise * self._rng.standard_normal(self.pad)
        return np.concatenate([x, self._z])


def reach_cost(
    dim: int,
    T: int,
    goal: np.ndarray,
    start: np.ndarray | None = None,
    arrive_frac: float = 0.6,
    final_velocity_weight: float = 10.0,
    action_weight: float = 1e-2,
) -> StateTargetCost:
    """Track a straight path from ``start`` to ``goal`` (reached at ``arrive_frac * T``,
    then held) and stop there: the toy's stand-in for a demonstrated trajectory."""
    goal = np.asarray(goal, float)
    start = np.zeros(dim) if start is None else np.asarray(start, float)
    s = np.clip(np.arange(T) / max(1.0, arrive_frac * (T - 1)), 0.0, 1.0)
    path = start + s[:, None] * (goal - start)
    vel_w = np.zeros(T)
    vel_w[-1] = 1.0
    groups = {
        "position": CostGroup(tuple(range(dim)), path, weight=1.0, l1=1.0, l2=10.0, alpha=1e-4),
        "final_velocity": CostGroup(
            tuple(range(dim, 2 * dim)), np.zeros(dim), weight=final_velocity_weight,
            l1=1.0, l2=1.0, alpha=1e-4, time_weights=vel_w,
        ),
    }
    return StateTargetCost(groups, action_weight)
