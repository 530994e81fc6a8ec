"""One policy update per iteration: PILQR, LQR-only or PI2-only (``config.algorithm``).

PILQR (Chebotar et al. 2017), per iteration on the rollouts of the current policy:

1. fit linear-Gaussian dynamics under the GMM prior; average the cost's quadratic expansion;
2. residual cost = sampled cost - the model's cost of the same noise under the current
   policy; adjust the per-step KL multiplier from the ratio of residual to total
   cost-to-go (halve above ``res_ratio_dec``, double below ``res_ratio_inc``, clip);
3. LQR step with per-step KL bounds ``kl_step_t * mult_t`` -> K, k, cov;
4. PI2 on the residual cost (temperatures from the KL threshold on the full cost-to-go) of
   the samples' feedforward actions re-expressed under the LQR policy -> k, cov (damped);
5. new policy: K from LQR, k and cov from PI2.

LQR-only uses GPS's step rule (multiplier from predicted vs actual improvement of the
model's expected cost); PI2-only keeps K and updates k and cov on the full cost.

Ablations (``config``): ``step_rule="const"`` keeps the multiplier at 1; ``pi2_cost="full"``
weights PI2's samples by the full cost instead of the residual; ``pi2_cost="none"`` uses
the LQR policy as is (LQR with PILQR's step rule); ``kl_mode="total"`` bounds the KL summed
over the trajectory with one dual (GPS's default LQR) instead of one bound per step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from .config import ControllerConfig
from .cost import Cost, QuadraticCostApprox, evaluate_samples
from .dynamics import GMMPrior, LinearDynamics, fit_dynamics
from .lqr import approximated_cost, estimate_cost, lqr_update
from .pi2 import cost_to_go, pi2_update, solve_temperatures
from .policy import LinearGaussianPolicy, clamp_to_override, floor_variance
from .samples import Samples


@dataclass
class UpdateInfo:
    mean_cost: float  # mean total cost of the samples this update learned from
    step_mult: float  # mean per-step KL multiplier used
    kl: float  # mean per-step KL of the LQR step (nan for pi2)
    residual_ratio: float  # residual / total cost (nan for lqr/pi2)
    lqr_converged: bool


@dataclass
class _Iteration:
    policy: LinearGaussianPolicy
    dynamics: LinearDynamics
    approx: QuadraticCostApprox


class TrajectoryOptimizer:
    def __init__(self, config: ControllerConfig, action_override: np.ndarray | None = None) -> None:
        self.config = config
        self.override = action_override
        T = config.episode_length
        self.step_mult = np.ones(T)
        self.eta = np.ones(T)
        self.prior = GMMPrior(
            max_clusters=config.prior.max_clusters,
            min_samples_per_cluster=config.prior.min_samples_per_cluster,
            max_samples=config.prior.max_samples,
            strength=config.prior.strength,
            seed=config.seed,
            max_em_iterations=config.prior.em_iterations,
        )
        self.prev: _Iteration | None = None

    # -- pieces -----------------------------------------------------------------
    def _fit(self, samples: Samples) -> LinearDynamics:
        """Dynamics of the policy's own actions (``config.dynamics_actions="commanded"``): LQR,
        the KL bound and PI2 all act on the command u, so the model must map u to the next
        state, the env's limits included (an axis held at a limit gets ~0 gain, as it has).
        A model fitted on the applied actions but used to plan commands (the ablation
        "applied") predicts motion that a clamp prevents, e.g. below the workspace floor."""
        cfg = self.config
        use_prior = cfg.prior.strength > 0
        U = samples.applied if cfg.dynamics_actions == "applied" and samples.applied is not None else samples.U
        if use_prior:
            self.prior.update(samples.X, U)
        return fit_dynamics(
            samples.X,
            U,
            self.prior if use_prior else None,
            cfg.dynamics_regularization,
            cfg.initial_state_var,
        )

    def _clip_mult(self, mult: np.ndarray) -> np.ndarray:
        lo, hi = self.config.step_mult_bounds()
        return np.clip(mult, lo, hi)

    def _lqr(self, policy: LinearGaussianPolicy, dyn: LinearDynamics, approx: QuadraticCostApprox):
        cfg = self.config
        res = lqr_update(
            policy, dyn, approx, cfg.kl_bounds() * self.step_mult, self.eta,
            cfg.min_eta, cfg.max_eta, cfg.kl_tolerance, cfg.eta_iterations, mode=cfg.kl_mode,
        )
        self.eta = res.eta
        return res

    def _res_percent_step(self, residual: np.ndarray, cs: np.ndarray) -> float:
        cfg = self.config
        res = np.mean(cost_to_go(np.abs(residual)), axis=0)
        act = np.maximum(np.mean(cost_to_go(np.abs(cs)), axis=0), 1e-300)
        ratio = res / act
        factor = np.where(ratio > cfg.res_ratio_dec, 0.5, np.where(ratio < cfg.res_ratio_inc, 2.0, 1.0))
        self.step_mult = self._clip_mult(self.step_mult * factor)
        return float(ratio[0])

    def _improvement_step(self, policy: LinearGaussianPolicy, dyn: LinearDynamics, approx: QuadraticCostApprox) -> None:
        assert self.prev is not None
        cfg = self.config
        prev_cost = estimate_cost(self.prev.policy, self.prev.dynamics, self.prev.approx).sum()
        predicted = estimate_cost(policy, self.prev.dynamics, self.prev.approx).sum()
        actual = estimate_cost(policy, dyn, approx).sum()
        pred_impr, act_impr = prev_cost - predicted, prev_cost - actual
        # Quadratic model of improvement vs KL (GPS _set_new_mult); floor relative to the cost scale.
        floor = 1e-4 * max(abs(prev_cost), 1e-12)
        new_mult = pred_impr / (2.0 * max(floor, pred_impr - act_impr))
        new_mult = float(np.clip(new_mult, cfg.min_mult, cfg.max_mult))
        self.step_mult = self._clip_mult(self.step_mult * new_mult)

    # -- the update -------------------------------------------------------------
    def update(self, policy: LinearGaussianPolicy, samples: Samples, cost: Cost) -> tuple[LinearGaussianPolicy, UpdateInfo]:
        """New policy from rollouts of ``policy`` (their costs are filled in on ``samples``).

        BLAS runs single-threaded here by default (``config.blas_threads``): the matrices
        are small and multi-threaded BLAS was several times slower on them.
        """
        with threadpool_limits(limits=self.config.blas_threads):
            return self._update(policy, samples, cost)

    def _update(self, policy: LinearGaussianPolicy, samples: Samples, cost: Cost) -> tuple[LinearGaussianPolicy, UpdateInfo]:
        cfg = self.config
        if samples.T != cfg.episode_length or policy.T != cfg.episode_length:
            raise ValueError(
                f"episode length mismatch: config T={cfg.episode_length}, samples T={samples.T}, policy T={policy.T}"
            )
        cs, approx = evaluate_samples(cost, samples.X, samples.U)
        samples.costs = cs
        mean_cost = float(cs.sum(axis=1).mean())
        if cfg.algorithm == "pi2":
            new, info = self._update_pi2(policy, samples, cs, mean_cost)
        else:
            dyn = self._fit(samples)
            if cfg.algorithm == "lqr":
                new, info = self._update_lqr(policy, samples, dyn, approx, mean_cost)
            else:
                new, info = self._update_pilqr(policy, samples, cs, dyn, approx, mean_cost)
            self.prev = _Iteration(policy, dyn, approx)
        return clamp_to_override(floor_variance(new, cfg.min_variance), self.override, cfg.min_variance), info

    def _update_lqr(self, policy, samples, dyn, approx, mean_cost):
        cfg = self.config
        if self.prev is not None and cfg.resolved_step_rule() == "improvement":
            self._improvement_step(policy, dyn, approx)
        res = self._lqr(policy, dyn, approx)
        return res.policy, UpdateInfo(mean_cost, float(self.step_mult.mean()), float(res.kl.mean()), float("nan"), res.converged)

    def _update_pilqr(self, policy, samples, cs, dyn, approx, mean_cost):
        cfg = self.config
        residual = cs - approximated_cost(samples.noise, policy, dyn, approx)
        ratio = float("nan")
        if self.prev is not None:
            rule = cfg.resolved_step_rule()
            if rule == "res_percent":
                ratio = self._res_percent_step(residual, cs)
            elif rule == "improvement":
                self._improvement_step(policy, dyn, approx)
        res = self._lqr(policy, dyn, approx)
        lqr = res.policy
        if cfg.pi2_cost == "none":
            return lqr, UpdateInfo(mean_cost, float(self.step_mult.mean()), float(res.kl.mean()), ratio, res.converged)
        # The samples' exploration re-expressed under the LQR policy's feedforward and covariance.
        ffw = lqr.k + np.einsum("tij,ntj->nti", lqr.chol, samples.noise)
        # Temperatures from the full cost-to-go (Chebotar et al. 2017; GPS's TrajOptPILQR), never sharper than the
        # KL bound allows on the residual the weights are applied to: a few failed rollouts (push-direction-change's
        # first iteration, cost 389 against 164) left the full cost's temperatures so low that the residual's
        # weights went one-hot at every step and the damped covariance fell to a millionth in one update.
        temps = np.maximum(solve_temperatures(cost_to_go(cs), cfg.pi2.kl_threshold, cfg.pi2.min_temperature),
                           solve_temperatures(cost_to_go(residual if cfg.pi2_cost == "residual" else cs),
                                              cfg.pi2.kl_threshold, cfg.pi2.min_temperature))
        k, cov, _ = pi2_update(
            ffw, residual if cfg.pi2_cost == "residual" else cs, lqr.cov, temperatures=temps,
            covariance_damping=cfg.pi2.covariance_damping,
        )
        new = LinearGaussianPolicy.from_cov(lqr.K, k, cov)
        return new, UpdateInfo(mean_cost, float(self.step_mult.mean()), float(res.kl.mean()), ratio, res.converged)

    def _update_pi2(self, policy, samples, cs, mean_cost):
        cfg = self.config
        ffw = samples.U - np.einsum("tux,ntx->ntu", policy.K, samples.X)
        k, cov, _ = pi2_update(
            ffw, cs, policy.cov, kl_threshold=cfg.pi2.kl_threshold,
            min_temperature=cfg.pi2.min_temperature, covariance_damping=cfg.pi2.covariance_damping,
        )
        new = LinearGaussianPolicy.from_cov(policy.K, k, cov)
        return new, UpdateInfo(mean_cost, 1.0, float("nan"), float("nan"), True)
