"""The cost interface between whoever computes a cost (the graph service, the controller's own
costs) and the controller that minimises it: a cost's value and derivatives along a rollout."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass
class CostDerivs:
    l: np.ndarray  # (T,)
    lx: np.ndarray  # (T, dX)
    lu: np.ndarray  # (T, dU)
    lxx: np.ndarray  # (T, dX, dX)
    luu: np.ndarray  # (T, dU, dU)
    lux: np.ndarray  # (T, dU, dX)

    @classmethod
    def zeros(cls, T: int, dX: int, dU: int) -> CostDerivs:
        return cls(
            np.zeros(T),
            np.zeros((T, dX)),
            np.zeros((T, dU)),
            np.zeros((T, dX, dX)),
            np.zeros((T, dU, dU)),
            np.zeros((T, dU, dX)),
        )


@runtime_checkable
class Cost(Protocol):
    def eval(self, X: np.ndarray, U: np.ndarray) -> CostDerivs:
        """Cost and derivatives along one rollout, X (T, dX), U (T, dU)."""
        ...
