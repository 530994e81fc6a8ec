"""Trajectory optimisation (PILQR) of a time-varying linear-Gaussian controller."""

from .config import ControllerConfig, PI2Config, PriorConfig
from .cost import CostDerivs, CostGroup, Cost, QuadraticCost, StandInEndEffectorCost, StateTargetCost
from .node import ControllerNode, ImitationResult, RolloutEnv, collect_rollouts, imitate, run_iteration
from .plot import plot_cost_curve
from .policy import LinearGaussianPolicy, init_lqr
from .samples import Samples

__all__ = [
    "ControllerConfig",
    "ControllerNode",
    "Cost",
    "CostDerivs",
    "CostGroup",
    "ImitationResult",
    "LinearGaussianPolicy",
    "PI2Config",
    "PriorConfig",
    "QuadraticCost",
    "RolloutEnv",
    "Samples",
    "StandInEndEffectorCost",
    "StateTargetCost",
    "collect_rollouts",
    "imitate",
    "init_lqr",
    "plot_cost_curve",
    "run_iteration",
]
