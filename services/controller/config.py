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

from common import keys
from common.gripper import demo_gripper_schedule, gripper_schedule
from common.tasks import ActionSpace, get_task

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
    min_variance: float = 1e-6  # floor for zero init variances and for overridden action dims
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
    stop_on_success: bool = field(default=False, metadata={"help": "stop updating once the mean execution succeeds (judged the same)"})
    mean_tries: int = field(default=3, metadata={"help": "tries of a mean execution whose graph state was invalid before the run stops"})

    def __post_init__(self) -> None:
        if self.iterations < 1:
            raise ValueError(f"iterations {self.iterations}: at least 1")
        if self.rollouts != 0 and self.rollouts < 2:
            raise ValueError(f"rollouts {self.rollouts}: at least 2 (or 0 for the task's)")
        for name, allowed in (("algorithm", ALGORITHMS), ("dynamics_actions", DYNAMICS_ACTIONS), ("select", SELECT), ("yaw", YAW)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} {getattr(self, name)!r}: expected one of {', '.join(allowed)}")
        if not (np.isfinite(self.init_var_scale) and self.init_var_scale > 0):
            raise ValueError(f"init_var_scale {self.init_var_scale}: must be positive")
        if not (np.isfinite(self.final_weight) and self.final_weight > 0):
            raise ValueError(f"final_weight {self.final_weight}: must be positive")
        if self.mean_tries < 1:
            raise ValueError(f"mean_tries {self.mean_tries}: at least 1")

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



COSTS = ("graph", "stand-in")  # stand-in: tests of the loop only
PERCEPTIONS = ("learned", "groundtruth")  # groundtruth: a NAMED ORACLE, only when asked


@dataclass(frozen=True)
class RunConfig:
    """One imitation run over the bus (``veg controller`` / ``veg imitate``)."""

    task: str = field(default="push-straight", metadata={"help": "task of common.tasks"})
    seed: int = field(default=0, metadata={"help": "scene seed of the run (start perturbation) and of the exploration noise"})
    variation: dict = field(default_factory=dict, metadata={"help": "scene variation for every reset, as JSON"})
    rigs: tuple[str, ...] = field(default=("robot",), metadata={"help": "simulator workers' rigs (veg controller)"})
    cost: str = field(default="graph", metadata={
        "help": "'graph': the graph cost (Eq. 1, services/graph) on the state the graph service publishes per step; "
                "'stand-in': a cost from the robot's own state, for tests of the loop only (says nothing about imitation)",
        "choices": COSTS})
    perception: str = field(default="learned", metadata={
        "help": "graph cost: where the graph's object nodes come from: 'learned' (the objects service) or 'groundtruth' "
                "(a NAMED ORACLE: the simulator's ground truth, veg sim --perception groundtruth)", "choices": PERCEPTIONS})
    demo: str = field(default="", metadata={
        "help": "graph cost: the demonstration graph file (.npz) the graph services also read; veg imitate --perception "
                "groundtruth records one when empty (<out>/imitation_demo.npz); learned perception: a veg demo parse file (or one veg imitate wrote), "
                "or empty with --demo-groundtruth; either way veg imitate registers it onto the robot scene from what the objects model sees there at reset"})
    demo_groundtruth: bool = field(default=False, metadata={
        "help": "veg imitate, learned perception without --demo: record the simulated hand's demonstration from ground truth (a NAMED "
                "ORACLE for the demonstration side only; the robot side's perception stays learned). Off by default: without it a "
                "learned run needs --demo (veg demo record, then veg demo parse)"})
    objects_model: str = field(default="", metadata={"help": "veg imitate, learned perception: the objects service's model file (veg train objects); empty with --demo-groundtruth: trained for the run's scenes into <out>/objects.pt"})
    camera: str = field(default="front", metadata={"help": "graph cost: the camera whose perception the graph joins"})
    graph_timeout_s: float = field(default=5.0, metadata={
        "help": "graph cost: seconds a step waits for its graph state after the simulator's reply; then the step is invalid "
                "and its rollout is redone"})
    standin_offset: tuple[float, float, float] = field(default=(0.10, 0.0, 0.0), metadata={"help": "stand-in cost: end-effector path from its start (m)"})
    gripper_schedule: str = field(default="", metadata={"help": "stack tasks: gripper per step, e.g. open*12,closed*18"})
    out: str = field(default="", metadata={"help": "output folder (default out/imitate-<task>)"})
    record_final: bool = field(default=True, metadata={"help": "record the final rollouts to <out>/final_rollouts.mcap"})
    step_timeout_s: float = field(default=60.0, metadata={"help": "seconds to wait for a simulator reply"})
    imitation: ImitationSettings | None = field(default=None, metadata={
        "help": "the imitation loop's settings (their own flags); None: the task's (ImitationSettings.for_task)"})

    def __post_init__(self) -> None:
        get_task(self.task)
        if self.imitation is None:
            object.__setattr__(self, "imitation", ImitationSettings.for_task(self.task))
        if not self.rigs:
            raise ValueError("rigs: name at least one simulator rig")
        for rig in self.rigs:
            if keys.rig_kind(rig) != "robot":
                raise ValueError(f"rigs: {rig!r} is a demonstration rig; the controller learns on robot rigs (robot, robot-N)")
        if len(set(self.rigs)) != len(self.rigs):
            raise ValueError(f"rigs {self.rigs}: each rig once")
        if self.cost not in COSTS:
            raise ValueError(f"cost {self.cost!r}: expected one of {', '.join(COSTS)}")
        if self.perception not in PERCEPTIONS:
            raise ValueError(f"perception {self.perception!r}: expected one of {', '.join(PERCEPTIONS)}")
        if not (np.isfinite(self.graph_timeout_s) and self.graph_timeout_s > 0):
            raise ValueError(f"graph_timeout_s {self.graph_timeout_s}: must be positive")
        if self.demo and not self.demo.endswith(".npz"):
            raise ValueError(f"demo {self.demo!r}: expected a demonstration graph file F.npz")
        keys.camera_rgbd("robot", self.camera)
        if not all(np.isfinite(self.standin_offset)) or np.linalg.norm(self.standin_offset) > 0.3:
            raise ValueError(f"standin_offset {self.standin_offset}: finite, at most 0.3 m long")
        if not self.step_timeout_s > 0:
            raise ValueError(f"step_timeout_s {self.step_timeout_s}: must be positive")
        gripper_schedule(self.gripper_schedule, self.task)

    @property
    def out_dir(self) -> str:
        return self.out or f"out/imitate-{self.task}"

    def controller_config(self) -> ControllerConfig:
        """The stand-in cost's PILQR settings (the task's exploration; the graph cost's: ``ImitationSettings.controller_config``)."""
        s = self.imitation
        extra = {"rollouts": s.rollouts} if s.rollouts else {}
        return ControllerConfig.for_task(self.task, algorithm=s.algorithm, iterations=s.iterations, seed=self.seed,
                                         max_workers=len(self.rigs), **extra)


@dataclass(frozen=True)
class WorkersConfig:
    """The simulator workers ``veg imitate`` starts itself (rigs robot-0 ... robot-<n-1>)."""

    workers: int = field(default=2, metadata={"help": "simulator processes to start (rigs robot-0 ...)"})
    sim_args: str = field(default="", metadata={"help": "extra flags for each simulator, e.g. \"--substeps 48\""})
    worker_restarts: int = field(default=3, metadata={"help": "crashes of one worker (within 60 s) that are restarted; the run goes on without a worker past them"})

    def __post_init__(self) -> None:
        if not 1 <= self.workers <= 8:
            raise ValueError(f"workers {self.workers}: 1 to 8")
        if self.worker_restarts < 0:
            raise ValueError(f"worker_restarts {self.worker_restarts}: 0 or more")

    @property
    def rigs(self) -> tuple[str, ...]:
        return tuple(f"robot-{i}" for i in range(self.workers))


def rigs_in_use(alive: list, rigs: tuple[str, ...]) -> str | None:
    """What ``veg imitate`` must not share: services already up on the rigs it is about to start
    (``alive``: the bus's liveliness tokens, ``common.keys.AliveToken``). Two runs on one bus with
    the same rig names would step and reset each other's simulators; None when the rigs are free."""
    taken = [t for t in alive if t.rig in rigs]
    if not taken:
        return None
    names = ", ".join(f"{t.service}@{t.rig} ({t.instance})" for t in taken)
    return (f"this bus already has services on the rigs this run starts: {names}. Another veg imitate, or workers "
            "started by hand? Stop them, or give this run a bus of its own (VEG_BUS_PORT=N or --bus-config)")


@dataclass(frozen=True)
class GripperPlan:
    """The gripper commands of a run: ``override`` ((T, 4), command in column 3; None: none fixed),
    ``source`` ("--gripper-schedule", "demonstration" or None: the task has no gripper action, or
    the stand-in cost without a flag leaves it to the policy) and the schedule ``text``."""

    override: np.ndarray | None
    source: str | None
    text: str = ""


def resolve_gripper(config: "RunConfig") -> GripperPlan:
    """Which gripper schedule a run uses. ``--gripper-schedule`` wins when given. Otherwise a task
    with a gripper action (stack, stack-simple) on the graph cost takes the demonstration's
    open/close sequence (the paper's behavioural cloning of the gripper): the hands service's
    per-frame grasp states in the demonstration file's frames (``--demo``, from ``veg demo parse``;
    kept when ``veg imitate`` registers it), resampled to the episode (``common.gripper.episode_states``).
    A demonstration file that carries no gripper sequence - a plan only (ground truth), or frames whose
    hands service measured no thumb-index aperture in any frame - is a ValueError naming the file and the
    ``--gripper-schedule`` way out: no silent fallback to an open (or policy-driven) gripper."""
    if config.gripper_schedule:
        return GripperPlan(gripper_schedule(config.gripper_schedule, config.task), "--gripper-schedule", config.gripper_schedule)
    if get_task(config.task).action_space is not ActionSpace.STACK or config.cost != "graph" or not config.demo:
        return GripperPlan(None, None)
    from common.graph.demo import ImitationDemo

    dg = ImitationDemo.load(config.demo).frames
    if dg is None:
        raise ValueError(f"demo {config.demo}: task {config.task} takes its gripper schedule from the demonstration, and this "
                         "file holds no frames of it (a plan only: recorded from ground truth, or by an older veg imitate); use a "
                         "veg demo parse file, or name the schedule: --gripper-schedule open*N,closed*M,...")
    if not np.isfinite(dg.aperture).any():
        raise ValueError(f"demo {config.demo}: no gripper sequence: the hands service measured no thumb-index aperture in any of "
                         f"its {len(dg.stamps)} frames; name the schedule: --gripper-schedule open*N,closed*M,...")
    text, override = demo_gripper_schedule(dg.gripper_states(), config.task, dg.stamps)
    return GripperPlan(override, "demonstration", text)
