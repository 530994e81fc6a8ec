"""The rollout loop without transport: collect N rollouts with the current policy, cost them,
update. The Zenoh wiring (``__main__``) puts each env behind the bus; here an env is anything
with ``reset(seed) -> x0`` and ``step(u) -> x``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from tqdm.auto import tqdm

from .config import ControllerConfig
from .errors import EnvLost  # noqa: F401 - re-exported: raised by RolloutEnvs, handled here
from .cost import Cost, evaluate_samples
from .optimizer import TrajectoryOptimizer, UpdateInfo
from .policy import LinearGaussianPolicy, clamp_to_override, init_lqr
from .samples import Samples

log = logging.getLogger("veg.controller")


@runtime_checkable
class RolloutEnv(Protocol):
    """An env may also have ``available`` (bool: whether its worker is up; absent means always) and
    raise :class:`EnvLost` from ``reset``/``step`` when its worker goes away."""

    def reset(self, seed: int) -> np.ndarray:
        """Reset to the task's initial configuration; returns the state x0 (dX,)."""
        ...

    def step(self, u: np.ndarray) -> np.ndarray:
        """Apply action u (dU,); returns the next state (dX,)."""
        ...


EnvSource = Sequence[RolloutEnv] | Callable[[], RolloutEnv]


def _check_override(override: np.ndarray | None, T: int, dU: int) -> np.ndarray | None:
    if override is None:
        return None
    override = np.asarray(override, float)
    if override.shape != (T, dU):
        raise ValueError(f"action_override has shape {override.shape}, expected (T, dU) = {(T, dU)}")
    return override


def rollout(
    env: RolloutEnv,
    policy: LinearGaussianPolicy,
    seed: int,
    noise: np.ndarray,
    action_override: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One episode of ``policy.T`` steps; returns X (T, dX), the commanded U (T, dU) and the applied
    A (T, dU): the env's ``applied`` action after each step where it has one (the simulator's
    limits), else the command (kept in ``Samples.applied``)."""
    T, dU, dX = policy.K.shape
    X = np.zeros((T, dX))
    U = np.zeros((T, dU))
    A = np.zeros((T, dU))
    x = np.asarray(env.reset(int(seed)), float)
    for t in range(T):
        if x.shape != (dX,) or not np.all(np.isfinite(x)):
            raise ValueError(f"env returned a bad state at step {t}: shape {x.shape}, expected ({dX},), finite")
        u = policy.act(t, x, noise[t])
        if action_override is not None:
            mask = ~np.isnan(action_override[t])
            u[mask] = action_override[t, mask]
        X[t], U[t], A[t] = x, u, u
        if t < T - 1:
            x = np.asarray(env.step(u), float)
        else:
            env.step(u)  # the last action is executed too; its outcome is not part of the cost
        applied = getattr(env, "applied", None)  # an env that limits actions says what it applied
        if applied is not None:
            A[t] = applied
    return X, U, A


def _resolve_envs(envs: EnvSource, n: int, max_workers: int) -> list[RolloutEnv]:
    if callable(envs) and not isinstance(envs, RolloutEnv):
        return [envs() for _ in range(min(n, max_workers))]
    envs = list(envs)  # type: ignore[arg-type]
    if not envs:
        raise ValueError("no envs given")
    return envs


def collect_rollouts(
    envs: EnvSource,
    policy: LinearGaussianPolicy,
    n_rollouts: int,
    rng: np.random.Generator,
    action_override: np.ndarray | None = None,
    max_workers: int = 8,
    lost_wait_s: float = 60.0,
    on_lost: Callable[[EnvLost, int], None] | None = None,
) -> Samples:
    """``n_rollouts`` episodes, spread over the envs (one thread per env, each env serial, each
    taking the next rollout to do from a shared queue).

    Reset seeds and exploration noise are drawn from ``rng`` up front, per rollout, so the result
    does not depend on thread scheduling nor on which env ran a rollout. An env that raises
    :class:`EnvLost` stops taking rollouts and its interrupted one goes back to the queue for the
    others; envs that are not ``available`` are left out; when none is, the rollouts wait up to
    ``lost_wait_s`` for one to come back (a restarted worker), then raise :class:`EnvLost`.
    ``on_lost(error, rollout)`` hears of every rollout redone (the run's fault log).
    """
    pool = _resolve_envs(envs, n_rollouts, max_workers)
    override = _check_override(action_override, policy.T, policy.dU)
    seeds = rng.integers(0, 2**31 - 1, size=n_rollouts)
    noise = rng.standard_normal((n_rollouts, policy.T, policy.dU))
    results: list[tuple[np.ndarray, np.ndarray, np.ndarray] | None] = [None] * n_rollouts
    todo: deque[int] = deque(range(n_rollouts))
    lock = threading.Lock()
    lost: list[EnvLost] = []

    def work(env: RolloutEnv) -> None:
        while True:
            with lock:
                if not todo:
                    return
                i = todo.popleft()
            try:
                results[i] = rollout(env, policy, int(seeds[i]), noise[i], override)
            except EnvLost as e:
                with lock:
                    todo.appendleft(i)
                    lost.append(e)
                log.warning("%s: redoing its rollout %d on the other workers", e, i)
                if on_lost is not None:
                    on_lost(e, i)
                return

    stalled = 0  # rounds in a row that finished no rollout (every env lost again at once)
    while todo:
        active, before = _available(pool, lost_wait_s), len(todo)
        if not active or stalled > 3 * len(pool):
            raise EnvLost(", ".join(sorted({e.worker for e in lost})) or "(all)", f"lost, and no worker came back within {lost_wait_s:g} s")
        if len(active) == 1:
            work(active[0])
        else:
            with ThreadPoolExecutor(max_workers=min(len(active), max_workers)) as ex:
                for f in [ex.submit(work, env) for env in active[:max_workers]]:
                    f.result()
        stalled = stalled + 1 if len(todo) == before else 0
    X = np.stack([r[0] for r in results])  # type: ignore[index]
    U = np.stack([r[1] for r in results])  # type: ignore[index]
    A = np.stack([r[2] for r in results])  # type: ignore[index]
    return Samples(X, U, noise, applied=A)


def _available(pool: list[RolloutEnv], wait_s: float) -> list[RolloutEnv]:
    """The envs whose workers are up, waiting up to ``wait_s`` for one when none is."""
    deadline = time.monotonic() + wait_s
    while True:
        active = [e for e in pool if getattr(e, "available", True)]
        if active or time.monotonic() >= deadline:
            return active
        time.sleep(0.1)


def run_iteration(
    envs: EnvSource,
    policy: LinearGaussianPolicy,
    cost: Cost,
    rng: np.random.Generator,
    n_rollouts: int = 8,
    action_override: np.ndarray | None = None,
    max_workers: int = 8,
) -> Samples:
    """Collect ``n_rollouts`` with ``policy`` and fill in their per-step costs."""
    samples = collect_rollouts(envs, policy, n_rollouts, rng, action_override, max_workers)
    samples.costs = np.stack([cost.eval(x, u).l for x, u in zip(samples.X, samples.U)])
    return samples


def initial_policy(
    config: ControllerConfig, x0: np.ndarray, action_override: np.ndarray | None = None,
    initial_actions: np.ndarray | None = None,
) -> LinearGaussianPolicy:
    """GPS-style init_lqr policy (holds x0; variance ``config.init_var`` per action dim); with
    ``initial_actions`` (T, dU, NaN where none) its mean action there instead (a warm start)."""
    pol = init_lqr(x0, config.dU, config.episode_length, config.policy_init_var())
    if initial_actions is not None:
        a = _check_override(initial_actions, config.episode_length, config.dU)
        mask = ~np.isnan(a)
        k = pol.k.copy()
        k[mask] = a[mask]
        pol = LinearGaussianPolicy.from_cov(pol.K, k, pol.cov)
    return clamp_to_override(pol, action_override, config.min_variance)


class ControllerNode:
    """Holds the policy and the optimiser state; ``step()`` = rollouts + one update."""

    def __init__(
        self,
        config: ControllerConfig,
        envs: EnvSource,
        cost: Cost,
        policy: LinearGaussianPolicy | None = None,
        action_override: np.ndarray | None = None,
        initial_actions: np.ndarray | None = None,
        x0: np.ndarray | None = None,
    ) -> None:
        self.config = config
        self.cost = cost
        self.envs = _resolve_envs(envs, config.rollouts, config.max_workers)
        self.override = _check_override(action_override, config.episode_length, config.dU)
        self.rng = np.random.default_rng(config.seed)
        self.on_lost: Callable[[EnvLost, int], None] | None = None  # told of every rollout redone (the run's fault log)
        if policy is None:
            if x0 is None:  # the state the initial policy holds: the first env's at reset, unless given
                x0 = np.asarray(self.envs[0].reset(config.seed), float)
            policy = initial_policy(config, x0, self.override, initial_actions)
        if policy.T != config.episode_length or policy.dU != config.dU:
            raise ValueError(
                f"policy (T={policy.T}, dU={policy.dU}) does not match config "
                f"(T={config.episode_length}, dU={config.dU})"
            )
        self.policy = policy
        self.optimizer = TrajectoryOptimizer(config, self.override)

    def collect(self) -> Samples:
        return collect_rollouts(
            self.envs, self.policy, self.config.rollouts, self.rng, self.override, self.config.max_workers, on_lost=self.on_lost
        )

    def step(self) -> tuple[Samples, UpdateInfo]:
        samples = self.collect()
        self.policy, info = self.optimizer.update(self.policy, samples, self.cost)
        return samples, info


class BestPolicy:
    """The best policy seen so far by a score (lower is better), so that a later update that
    makes things worse cannot lose it. ``offer(i, policy, score)`` keeps ``policy`` (the one
    after ``i`` updates) when its score is finite and strictly below the best so far."""

    def __init__(self) -> None:
        self.policy: LinearGaussianPolicy | None = None
        self.score = float("inf")
        self.iteration = -1

    def offer(self, iteration: int, policy: LinearGaussianPolicy, score: float) -> bool:
        if np.isfinite(score) and score < self.score:
            self.policy, self.score, self.iteration = policy, float(score), int(iteration)
            return True
        return False


@dataclass
class ImitationResult:
    policy: LinearGaussianPolicy  # the returned policy: the best one seen (keep_best) or the last
    costs: np.ndarray  # (n_iterations + 1,) mean total rollout cost; [i] = of the policy after i updates
    X: np.ndarray  # final rollouts (N, T, dX), from the returned policy
    U: np.ndarray  # (N, T, dU)
    info: list[UpdateInfo] = field(default_factory=list)
    best_iteration: int = -1  # updates behind the returned policy (-1: keep_best off)


def imitate(
    config: ControllerConfig,
    envs: EnvSource,
    cost: Cost,
    n_iterations: int | None = None,
    progress: bool = True,
    action_override: np.ndarray | None = None,
    policy: LinearGaussianPolicy | None = None,
    callback: Callable[[int, Samples, UpdateInfo], None] | None = None,
    keep_best: bool | None = None,
) -> ImitationResult:
    """Run ``n_iterations`` (default ``config.iterations``) updates, then one last batch of
    rollouts with the final policy. ``callback(i, samples, info)`` runs after each update.

    ``keep_best`` (default ``config.keep_best``): the policy returned is the one whose rollouts
    had the lowest mean cost (each iteration's rollouts score the policy that drew them, the
    last batch the final policy); when that is not the final policy, the last batch of rollouts
    is drawn again from the kept one, so ``X``/``U``/``costs[-1]`` describe the returned policy.
    """
    n_iterations = config.iterations if n_iterations is None else n_iterations
    keep_best = config.keep_best if keep_best is None else keep_best
    node = ControllerNode(config, envs, cost, policy, action_override)
    best = BestPolicy()
    costs: list[float] = []
    infos: list[UpdateInfo] = []
    bar = tqdm(range(n_iterations), desc=f"{config.algorithm} {config.task}".strip(), disable=not progress)
    for i in bar:
        drawn = node.policy
        samples, info = node.step()
        best.offer(i, drawn, info.mean_cost)
        costs.append(info.mean_cost)
        infos.append(info)
        bar.set_postfix(cost=f"{info.mean_cost:.4g}", mult=f"{info.step_mult:.2g}")
        if callback is not None:
            callback(i, samples, info)
    final = node.collect()
    final.costs, _ = evaluate_samples(cost, final.X, final.U)
    final_cost = float(final.total_costs().mean())
    best.offer(n_iterations, node.policy, final_cost)
    if keep_best and best.policy is not None and best.policy is not node.policy:
        log.info("keeping the policy after %d updates (mean cost %.4g; the last one's %.4g)",
                 best.iteration, best.score, final_cost)
        node.policy = best.policy
        final = node.collect()
        final.costs, _ = evaluate_samples(cost, final.X, final.U)
        final_cost = float(final.total_costs().mean())
    costs.append(final_cost)
    bar.close()
    return ImitationResult(node.policy, np.asarray(costs), final.X, final.U, infos,
                           best.iteration if keep_best else -1)
