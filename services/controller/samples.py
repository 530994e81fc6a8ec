"""A batch of rollouts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Samples:
    X: np.ndarray  # (N, T, dX) states x_0 .. x_{T-1}
    U: np.ndarray  # (N, T, dU) executed actions
    noise: np.ndarray  # (N, T, dU) standard-normal noise behind the policy's actions
    costs: np.ndarray | None = None  # (N, T)
    applied: np.ndarray | None = None  # (N, T, dU) what the env applied after its limits (None: = U)

    def __post_init__(self) -> None:
        N, T = self.X.shape[:2]
        if self.U.shape[:2] != (N, T) or self.noise.shape != self.U.shape:
            raise ValueError(
                f"inconsistent sample shapes X {self.X.shape}, U {self.U.shape}, noise {self.noise.shape}"
            )

    @property
    def N(self) -> int:
        return self.X.shape[0]

    @property
    def T(self) -> int:
        return self.X.shape[1]

    def total_costs(self) -> np.ndarray:
        if self.costs is None:
            raise ValueError("samples have no costs yet")
        return self.costs.sum(axis=1)
