"""Controller settings: PILQR / LQR / PI2 hyperparameters, built per task from ``common.tasks``.

Defaults follow GPS's PILQR configuration (Chebotar et al. 2017, cbfinn/gps ``ALG_PILQR``):
the step multiplier bounds are per-time-step schedules, linear over the horizon, min 0.01 -> 0.5
and max 10 -> 5 (GPS writes them as ``np.linspace(.., .., 100)`` for T=100; here they are
stretched over T). The VEG authors' configs had min and max swapped.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

import numpy as np

from common.tasks import get_task

Algorithm = Literal["pilqr", "lqr", "pi2"]
ALGORITHMS: tuple[str, ...] = ("pilqr", "lqr", "pi2")
KL_MODES: tuple[str, ...] = ("per_step", "total")
STEP_RULES: tuple[str, ...] = ("auto", "res_percent", "improvement", "const")
PI2_COSTS: tuple[str, ...] = ("residual", "full", "none")
DYNAMICS_ACTIONS: tuple[str, ...] = ("commanded", "applied")


def _positive(obj: Any, prefix: str, *names: str, strict: bool = True) -> None:
    for n in names:
        v = getattr(obj, n)
        if not np.isfinite(v) or (v <= 0 if strict else v < 0):
            rel = ">" if strict else ">="
            raise ValueError(f"{prefix}{n} must be finite and {rel} 0, got {v!r}")


@dataclass(frozen=True)
class PriorConfig:
    """GMM dynamics prior (GPS DynamicsPriorGMM)."""

    max_clusters: int = 20
    min_samples_per_cluster: int = 20
    max_samples: int = 20  # rollouts kept for the GMM
    strength: float = 1.0  # 0 disables the prior (plain per-step least squares)
    em_iterations: int = 100

    def __post_init__(self) -> None:
        for n in ("max_clusters", "min_samples_per_cluster", "max_samples", "em_iterations"):
            v = getattr(self, n)
            if not isinstance(v, (int, np.integer)) or v < (2 if n == "max_clusters" else 1):
                raise ValueError(f"prior.{n} must be an integer >= {2 if n == 'max_clusters' else 1}, got {v!r}")
        _positive(self, "prior.", "strength", strict=False)


@dataclass(frozen=True)
class PI2Config:
    kl_threshold: float = 1.0  # REPS-style KL threshold for the per-step temperatures
    min_temperature: float = 1e-3
    covariance_damping: float = 2.0  # <= 0: plain weighted covariance

    def __post_init__(self) -> None:
        _positive(self, "pi2.", "kl_threshold", "min_temperature")
        if not np.isfinite(self.covariance_damping):
            raise ValueError(f"pi2.covariance_damping must be finite, got {self.covariance_damping!r}")


@dataclass(frozen=True)
class ControllerConfig:
    task: str = ""
    algorithm: Algorithm = "pilqr"
    iterations: int = 15
    rollouts: int = 8  # per update
    episode_length: int = 30  # T
    init_var: tuple[float, ...] = (0.001, 0.001, 0.001, 0.02)  # initial policy variance per action dim
    min_variance: float = 1e-6  # floor of every action variance (exploration never collapses below it); overridden dims get it
    # KL bound per step: kl_step at t = 0, linearly to kl_step_final at T-1 (None: constant).
    kl_step: float = 0.4
    kl_step_final: float | None = 0.2
    # Per-step clip of the KL multiplier: linear over T from min/max_step_mult (t = 0) to
    # min/max_step_mult_final (t = T-1); None: constant (GPS's plain LQR uses 0.01 and 10).
    min_step_mult: float = 0.01
    max_step_mult: float = 10.0
    min_step_mult_final: float | None = 0.5
    max_step_mult_final: float | None = 5.0
    # LQR step: one dual per step ("per_step", GPS's cons_per_step, PILQR's) or one dual and
    # one KL bound on the sum over the trajectory ("total", GPS's default LQR).
    kl_mode: str = "per_step"
    # Step rule: "auto" = res_percent for pilqr, improvement for lqr; "const" never adapts.
    step_rule: str = "auto"
    # PILQR's PI2 on: "residual" (PILQR), "full" cost (ablation), "none" (LQR policy as is).
    pi2_cost: str = "residual"
    # Actions the dynamics are fitted on: "commanded" (the policy's own u, which LQR plans with:
    # the env's limits are part of the dynamics, a saturated axis fitted with ~0 gain) or
    # "applied" (after the env's limits; an ablation: LQR then plans commands with a model of
    # applied actions, e.g. moving below the workspace floor it cannot reach; services/graph/README.md).
    dynamics_actions: str = "commanded"
    # LQR-only step rule: per-iteration factor on the multiplier, clipped to [min_mult, max_mult].
    min_mult: float = 0.1
    max_mult: float = 5.0
    # PILQR step rule: residual / total cost-to-go above dec halves, below inc doubles the step.
    res_ratio_dec: float = 0.2
    res_ratio_inc: float = 0.05
    min_eta: float = 1e-8
    max_eta: float = 1e16
    kl_tolerance: float = 0.1  # relative tolerance of the per-step KL constraint
    eta_iterations: int = 60
    dynamics_regularization: float = 1e-6
    initial_state_var: float = 1e-6
    prior: PriorConfig = field(default_factory=PriorConfig)
    pi2: PI2Config = field(default_factory=PI2Config)
    seed: int = 0
    max_workers: int = 8  # threads stepping envs in parallel
    blas_threads: int = 1  # BLAS threads during an update (small matrices: 1 is fastest)
    keep_best: bool = True  # imitate() returns the best policy seen (lowest mean rollout cost), not the last

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {self.algorithm!r}")
        for n, low in (("iterations", 0), ("rollouts", 2), ("episode_length", 2), ("eta_iterations", 1), ("max_workers", 1), ("blas_threads", 1)):
            v = getattr(self, n)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < low:
                raise ValueError(f"{n} must be an integer >= {low}, got {v!r}")
        if not isinstance(self.seed, (int, np.integer)):
            raise ValueError(f"seed must be an integer, got {self.seed!r}")
        iv = np.asarray(self.init_var, float)
        if iv.ndim != 1 or iv.size == 0 or not np.all(np.isfinite(iv)) or np.any(iv < 0):
            raise ValueError(f"init_var must be non-negative finite variances per action dim, got {self.init_var!r}")
        _positive(
            self, "", "min_variance", "kl_step", "min_step_mult", "max_step_mult", "min_mult",
            "max_mult", "res_ratio_dec", "res_ratio_inc", "min_eta", "max_eta", "kl_tolerance",
        )
        _positive(self, "", "dynamics_regularization", "initial_state_var", strict=False)
        if self.kl_step_final is not None:
            _positive(self, "", "kl_step_final")
        for n in ("min_step_mult_final", "max_step_mult_final"):
            if getattr(self, n) is not None:
                _positive(self, "", n)
        lo, hi = self.step_mult_bounds()
        if np.any(lo > hi):
            t = int(np.argmax(lo > hi))
            raise ValueError(
                f"min_step_mult ({lo[t]:g}) > max_step_mult ({hi[t]:g}) at step {t}; "
                "they look swapped (GPS: min 0.01 -> 0.5, max 10 -> 5)"
            )
        for n, allowed in (("kl_mode", KL_MODES), ("step_rule", STEP_RULES), ("pi2_cost", PI2_COSTS),
                           ("dynamics_actions", DYNAMICS_ACTIONS)):
            if getattr(self, n) not in allowed:
                raise ValueError(f"{n} must be one of {allowed}, got {getattr(self, n)!r}")
        if self.min_mult > self.max_mult:
            raise ValueError(f"min_mult ({self.min_mult}) > max_mult ({self.max_mult})")
        if self.res_ratio_inc > self.res_ratio_dec:
            raise ValueError(
                f"res_ratio_inc ({self.res_ratio_inc}) > res_ratio_dec ({self.res_ratio_dec})"
            )
        if self.min_eta >= self.max_eta:
            raise ValueError(f"min_eta ({self.min_eta}) >= max_eta ({self.max_eta})")
        if self.kl_tolerance >= 1:
            raise ValueError(f"kl_tolerance must be < 1, got {self.kl_tolerance}")
        if not isinstance(self.prior, PriorConfig):
            raise ValueError(f"prior must be a PriorConfig, got {type(self.prior).__name__}")
        if not isinstance(self.pi2, PI2Config):
            raise ValueError(f"pi2 must be a PI2Config, got {type(self.pi2).__name__}")

    @property
    def dU(self) -> int:
        return len(self.init_var)

    def policy_init_var(self) -> np.ndarray:
        """Initial variance per action dim, zeros (e.g. the stack gripper) floored."""
        return np.maximum(np.asarray(self.init_var, float), self.min_variance)

    def kl_bounds(self) -> np.ndarray:
        """Base KL bound per step, (T,)."""
        end = self.kl_step if self.kl_step_final is None else self.kl_step_final
        return np.linspace(self.kl_step, end, self.episode_length)

    def step_mult_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-step (min, max) of the KL multiplier, each (T,)."""
        T = self.episode_length

        def ramp(a: float, b: float | None) -> np.ndarray:
            return np.linspace(a, a if b is None else b, T)

        return ramp(self.min_step_mult, self.min_step_mult_final), ramp(self.max_step_mult, self.max_step_mult_final)

    def resolved_step_rule(self) -> str:
        if self.step_rule != "auto":
            return self.step_rule
        return "improvement" if self.algorithm == "lqr" else "res_percent"

    def with_(self, **changes: Any) -> ControllerConfig:
        return replace(self, **changes)

    @classmethod
    def for_task(cls, name: str, **overrides: Any) -> ControllerConfig:
        """Settings for a task of ``common.tasks`` (episode length, rollouts, init variance inside the
        simulator's action limits: :meth:`~common.tasks.TaskSettings.exploration_var`)."""
        task = get_task(name)
        known = {f.name for f in fields(cls)}
        unknown = set(overrides) - known
        if unknown:
            raise ValueError(f"unknown ControllerConfig field(s): {sorted(unknown)}")
        base: dict[str, Any] = dict(
            task=task.name,
            rollouts=task.rollouts_per_update,
            episode_length=task.episode_length,
            init_var=task.exploration_var(),
        )
        base.update(overrides)
        return cls(**base)


EXPLORATION_SCALE = 4.0 / 9.0  # see ImitationSettings.init_var_scale
SELECT = ("objects", "cost")
YAW = ("clone", "learn")
TILT = ("clone", "warm", "learn")
PATHS = ("hold", "hand")


@dataclass(frozen=True)
class ImitationSettings:
    """The imitation loop's settings. The defaults are the push tasks'; ``common.tasks.TASKS[t].imitation``
    names where a task departs from them (:meth:`for_task`)."""

    iterations: int = field(default=10, metadata={"help": "policy updates"})
    rollouts: int = field(default=0, metadata={"help": "noisy rollouts per update, and of the final judging (0: the task's; paper: 8, pour 10)"})
    algorithm: str = field(default="pilqr", metadata={"help": "update rule", "choices": ALGORITHMS})
    init_var_scale: float = field(default=EXPLORATION_SCALE, metadata={
        "help": "the task's initial exploration variance (common.tasks, capped at (limit/2)^2) times this; 4/9 makes it "
                "(limit/3)^2, ~0.3 %% of first actions clamped, so the dynamics are fitted where actions are applied"})
    dynamics_actions: str = field(default="commanded", metadata={
        "help": "the actions PILQR's dynamics are fitted on: the policy's commands, or 'applied' (after the simulator's "
                "limits; an ablation)", "choices": DYNAMICS_ACTIONS})
    final_weight: float = field(default=1.0, metadata={"help": "the last step's cost times this (GPS's final-step emphasis; 1: Eq. 1 as is)"})
    select: str = field(default="objects", metadata={
        "help": "which iteration's policy to keep: 'objects', the mean execution ending nearest the demonstration's final "
                "arrangement of objects (ties: the lower cost); 'cost', the lowest mean-execution cost", "choices": SELECT})
    keep_best: bool = field(default=True, metadata={"help": "keep the best policy by --select (off: the last update's)"})
    yaw: str = field(default="clone", metadata={
        "help": "push tasks: 'clone' the yaw actions from the demonstrator's thumb->index axis (a closed gripper's yaw is "
                "invisible to the graph), or 'learn' them", "choices": YAW})
    tilt: str = field(default="clone", metadata={
        "help": "pour: the can's tilt actions. 'clone': as the demonstrator's hand turned about the table's x axis "
                "(common.graph.cloning.clone_tilt_steps), fixed; 'warm': the initial policy's mean there, PILQR refining it on the "
                "graph cost (it trades the tilt away: docs/measurements/controller.md); 'learn': from zero", "choices": TILT})
    path: str = field(default="hold", metadata={
        "help": "the initial policy's mean moves: 'hold' still (GPS's init_lqr), or 'hand': along the demonstrator's grip point "
                "(the registered, retimed plan's thumb-index midpoint, from the arm's grip point at reset, at the retiming's "
                "speed; only the hand's moves where both start at an object), PILQR refining them", "choices": PATHS})
    stop_on_success: bool = field(default=False, metadata={"help": "stop updating once the mean execution succeeds (judged the same)"})
    mean_tries: int = field(default=3, metadata={"help": "tries of a mean execution, each on the next live worker, before the run may stop "
                                                              "(it stops only once mean_wait_s has passed too)"})
    mean_wait_s: float = field(default=30.0, metadata={"help": "seconds a mean execution whose worker or graph state was lost keeps being "
                                                                "redone on any live worker before the run stops: longer than Zenoh's 10 s lease, "
                                                                "so a paused or restarted service is back in time"})

    def __post_init__(self) -> None:
        if self.iterations < 1:
            raise ValueError(f"iterations {self.iterations}: at least 1")
        if self.rollouts != 0 and self.rollouts < 2:
            raise ValueError(f"rollouts {self.rollouts}: at least 2 (or 0 for the task's)")
        for name, allowed in (("algorithm", ALGORITHMS), ("dynamics_actions", DYNAMICS_ACTIONS), ("select", SELECT), ("yaw", YAW),
                               ("tilt", TILT), ("path", PATHS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} {getattr(self, name)!r}: expected one of {', '.join(allowed)}")
        if not (np.isfinite(self.init_var_scale) and self.init_var_scale > 0):
            raise ValueError(f"init_var_scale {self.init_var_scale}: must be positive")
        if not (np.isfinite(self.final_weight) and self.final_weight > 0):
            raise ValueError(f"final_weight {self.final_weight}: must be positive")
        if self.mean_tries < 1:
            raise ValueError(f"mean_tries {self.mean_tries}: at least 1")
        if not (np.isfinite(self.mean_wait_s) and self.mean_wait_s >= 0):
            raise ValueError(f"mean_wait_s {self.mean_wait_s}: must be 0 or more")

    @classmethod
    def for_task(cls, task: str, **given: Any) -> ImitationSettings:
        """The defaults, the task's departures (``common.tasks.TASKS[task].imitation``), then ``given``."""
        departures = dict(get_task(task).imitation)
        unknown = set(departures) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"task {task}: unknown imitation settings {sorted(unknown)} in common.tasks")
        return cls(**{**departures, **given})

    def controller_config(self, task: str, seed: int, workers: int) -> ControllerConfig:
        """PILQR's settings for this loop: the task's, with these settings' exploration, dynamics and iterations."""
        extra = {"rollouts": self.rollouts} if self.rollouts else {}
        var = tuple(self.init_var_scale * v for v in get_task(task).exploration_var())
        return ControllerConfig.for_task(task, algorithm=self.algorithm, iterations=self.iterations, seed=seed, max_workers=workers,
                                         keep_best=self.keep_best, init_var=var, dynamics_actions=self.dynamics_actions, **extra)
