"""Settings of one imitation run (``veg imitate``, ``veg controller``): ``RunConfig`` and the workers ``veg imitate``
starts (``WorkersConfig``); the loop's own are ``config.ImitationSettings``, PILQR's ``config.ControllerConfig``."""

from __future__ import annotations

import math
import shlex
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from common import keys
from common.graph.points import PointSettings
from common.matching import RIGID_THRESHOLD
from common.gripper import gripper_schedule
from common.tasks import EdgeWeights, get_task
from services.controller.config import ControllerConfig, ImitationSettings

COSTS = ("graph", "tcn", "stand-in")  # tcn: the TCN baseline (paper section 4); stand-in: tests of the loop only
TCN_DIM = 32  # the TCN embedding's size (services/tcn)
REMOTE_SERVICES = ("objects", "descriptors", "graph")  # veg imitate --remote: may run on another host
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
                "'tcn': the TCN baseline (services/tcn, a time-contrastive embedding of the frames trained for the task, "
                "alpha |z - w|^2 + beta sqrt(gamma + |z - w|^2) to the demonstration's embedding; PILQR on the robot's state and z, "
                "nothing cloned from the demonstration); "
                "'stand-in': a cost from the robot's own state, for tests of the loop only (says nothing about imitation)",
        "choices": COSTS})
    perception: str = field(default="learned", metadata={
        "help": "graph cost: where the graph's object nodes come from: 'learned' (the objects service) or 'groundtruth' "
                "(a NAMED ORACLE: the simulator's ground truth, veg sim --perception groundtruth)", "choices": PERCEPTIONS})
    demo: str = field(default="", metadata={
        "help": "graph cost: the demonstration. veg imitate, learned perception: a recording R.mcap (veg demo record, or a "
                "camera's): the run trains its objects detector on it, parses it and registers it (the whole job); or a demonstration "
                "file F.npz (veg demo parse, or one veg imitate wrote), with --objects-model. veg controller: the F.npz the graph "
                "services read. veg imitate --perception groundtruth records one when empty (<out>/imitation_demo.npz)"})
    record_demo: bool = field(default=False, metadata={
        "help": "veg imitate, learned perception: first record the demonstration with the simulated hand at the run's seed "
                "(veg demo record -> <out>/demo.mcap), then imitate it as --demo <out>/demo.mcap does"})
    cache: str = field(default="out/cache", metadata={
        "help": "veg imitate --demo R.mcap: folder of the models trained and the demonstrations parsed, each kept under a hash of "
                "what it was made from (a second run on the same recording and scene skips both); empty: no cache"})
    demo_groundtruth: bool = field(default=False, metadata={
        "help": "veg imitate, learned perception without --demo: record the simulated hand's demonstration from ground truth (a NAMED "
                "ORACLE for the demonstration side only; the robot side's perception stays learned). Off by default: without it a "
                "learned run needs --demo (veg demo record, then veg demo parse)"})
    objects_model: str = field(default="", metadata={"help": "veg imitate, learned perception: the objects service's model file (veg train objects); empty with --demo-groundtruth: trained for the run's scenes into <out>/objects.pt"})
    objects_steps: int = field(default=0, metadata={
        "help": "veg imitate without --objects-model: training steps of the run's objects detector (0: veg train objects' own default)"})
    descriptors_model: str = field(default="", metadata={
        "help": "veg imitate, a task whose point edges weigh > 0 (pour): the descriptors service's model file (veg train descriptors); "
                "empty: views of the robot's scene are collected and a model trained for it (cached)"})
    descriptors_seconds: float = field(default=120.0, metadata={
        "help": "veg imitate without --descriptors-model: training seconds of the run's descriptor model"})
    n_points: int = field(default=20, metadata={
        "help": "point edges (pour): point nodes per demonstration frame on each anchor's mask (veg graph --n-points)"})
    match_max_distance: float = field(default=math.inf, metadata={
        "help": "point edges: a match whose descriptor distance exceeds this is dropped (inf: keep all; veg graph --match-max-distance)"})
    point_rigid_threshold: float = field(default=RIGID_THRESHOLD, metadata={
        "help": "point edges: m within which matched pairs agree on the object's rigid motion (0: off; veg graph --point-rigid-threshold)"})
    edge_weight: str = field(default="", metadata={
        "help": "an ablation: edge weights in this run's cost instead of the task's, e.g. \"hand=0,point=2\" (kinds: object, hand, "
                "point; point=0: no point nodes and no descriptors service on the robot side; the demonstration is parsed as for "
                "the task); empty: the task's"})
    tcn_model: str = field(default="", metadata={
        "help": "--cost tcn: the TCN model file (veg train tcn); empty: trained for the run's task and scene (cached)"})
    tcn_steps: int = field(default=1500, metadata={"help": "--cost tcn without --tcn-model: training steps of its head"})
    anchor: str = field(default="saliency", metadata={
        "help": "an ablation: 'fixed' parses the demonstration with one anchor for every frame (the object that travels "
                "farthest) instead of motion saliency (veg demo parse --anchor); 'saliency': the paper's", "choices": ("saliency", "fixed")})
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
        if self.demo and Path(self.demo).suffix not in (".npz", ".mcap"):
            raise ValueError(f"demo {self.demo!r}: expected a recording R.mcap or a demonstration file F.npz")
        keys.camera_rgbd("robot", self.camera)
        if not all(np.isfinite(self.standin_offset)) or np.linalg.norm(self.standin_offset) > 0.3:
            raise ValueError(f"standin_offset {self.standin_offset}: finite, at most 0.3 m long")
        PointSettings(self.n_points, self.match_max_distance, self.point_rigid_threshold)  # checks them before any work
        self.edge_weights()  # checks the ablation's weights
        if not 0 < self.descriptors_seconds <= 3600:
            raise ValueError(f"descriptors_seconds {self.descriptors_seconds}: must be in (0, 3600]")
        if self.anchor not in ("saliency", "fixed"):
            raise ValueError(f"anchor {self.anchor!r}: expected saliency or fixed")
        if self.tcn_steps < 1:
            raise ValueError(f"tcn_steps {self.tcn_steps}: at least 1")
        if self.cost == "tcn" and self.perception != "learned":
            raise ValueError("cost tcn: the TCN baseline runs with learned perception (its graph service reports the objects)")
        if self.objects_steps < 0:
            raise ValueError(f"objects_steps {self.objects_steps}: 0 (the trainer's default) or more")
        if not self.step_timeout_s > 0:
            raise ValueError(f"step_timeout_s {self.step_timeout_s}: must be positive")
        gripper_schedule(self.gripper_schedule, self.task)

    def edge_weights(self) -> EdgeWeights:
        """The run's edge weights: the task's, with those ``edge_weight`` names in their place."""
        w = get_task(self.task).edge_weights
        if not self.edge_weight:
            return w
        given: dict[str, float] = {}
        for item in self.edge_weight.split(","):
            kind, eq, value = item.partition("=")
            kind = kind.strip()
            if not eq or kind not in ("object", "hand", "point"):
                raise ValueError(f"edge_weight {self.edge_weight!r}: expected kind=weight, ... with kinds object, hand, point")
            try:
                given[kind] = float(value)
            except ValueError:
                raise ValueError(f"edge_weight {self.edge_weight!r}: {value!r} is not a number") from None
            if not (np.isfinite(given[kind]) and given[kind] >= 0):
                raise ValueError(f"edge_weight {self.edge_weight!r}: weight {kind}={value} must be finite and >= 0")
        out = replace(w, **given)
        if out.object + out.hand + out.point <= 0:
            raise ValueError(f"edge_weight {self.edge_weight!r}: every edge would weigh 0")
        return out

    @property
    def graph_chain(self) -> bool:
        """Whether each worker's chain has a graph service (the graph cost, and the TCN baseline, whose graph
        service appends the embedding to the state and keeps reporting the objects)."""
        return self.cost in ("graph", "tcn")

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
    remote: tuple[str, ...] = field(default=(), metadata={
        "help": "services of each worker's chain that run elsewhere (objects, descriptors, graph: e.g. perception on a GPU host, "
                "`veg objects --rig robot-0 --model M` there): not started here; the run waits for them on the bus"})

    def __post_init__(self) -> None:
        if not 1 <= self.workers <= 8:
            raise ValueError(f"workers {self.workers}: 1 to 8")
        object.__setattr__(self, "remote", tuple(x for r in self.remote for x in r.split(",") if x))  # --remote objects,descriptors too
        bad = [r for r in self.remote if r not in REMOTE_SERVICES]
        if bad:
            raise ValueError(f"remote {', '.join(bad)}: a service of the chain that may run elsewhere is one of {', '.join(REMOTE_SERVICES)}")
        if self.worker_restarts < 0:
            raise ValueError(f"worker_restarts {self.worker_restarts}: 0 or more")

    @property
    def rigs(self) -> tuple[str, ...]:
        return tuple(f"robot-{i}" for i in range(self.workers))


# s: how long the check for rigs in use waits for the bus's liveliness replies (they come at once on a quiet
# machine; at load 8 a 1 s wait missed a simulator that `veg list` had seen, and the second run started)
ALIVE_TIMEOUT_S = 5.0


def rigs_in_use(alive: list, rigs: tuple[str, ...], remote: tuple[str, ...] = ()) -> str | None:
    """What ``veg imitate`` must not share: services already up on the rigs it is about to start
    (``alive``: the bus's liveliness tokens, ``common.keys.AliveToken``), less the ``remote`` ones it
    waits for instead of starting. Two runs on one bus with the same rig names would step and reset
    each other's simulators; None when the rigs are free."""
    taken = [t for t in alive if t.rig in rigs and t.service not in remote]
    if not taken:
        return None
    names = ", ".join(f"{t.service}@{t.rig} ({t.instance})" for t in taken)
    return (f"this bus already has services on the rigs this run starts: {names}. Another veg imitate, or workers "
            "started by hand? Stop them, or give this run a bus of its own (VEG_BUS_PORT=N or --bus-config)")


def worker_specs(config: RunConfig, workers: WorkersConfig) -> tuple[list[str], dict[str, list[str]]]:
    """The processes ``veg imitate`` starts, and their flags."""
    specs, extra = [], {}
    sim = shlex.split(workers.sim_args)
    for rig in config.rigs:
        specs.append(f"sim@{rig}")
        extra[f"sim@{rig}"] = sim + (["--perception", "groundtruth"] if config.graph_chain and config.perception == "groundtruth" else [])
        if not config.graph_chain:
            continue
        if config.perception == "learned":
            specs.append(f"objects@{rig}")
            extra[f"objects@{rig}"] = ["--model", config.objects_model, "--camera", config.camera]
            if config.edge_weights().point > 0:  # point nodes: the robot frames' descriptor images
                specs.append(f"descriptors@{rig}")
                extra[f"descriptors@{rig}"] = ["--model", config.descriptors_model, "--camera", config.camera]
        if config.cost == "tcn":
            specs.append(f"tcn@{rig}")
            extra[f"tcn@{rig}"] = ["--model", config.tcn_model, "--camera", config.camera]
        specs.append(f"graph@{rig}")
        extra[f"graph@{rig}"] = ["--demo", config.demo, "--perception", config.perception, "--camera", config.camera]
        if config.cost == "tcn":
            extra[f"graph@{rig}"] += ["--embedding", str(TCN_DIM)]
        if config.edge_weights().point > 0:
            extra[f"graph@{rig}"] += ["--n-points", str(config.n_points), "--match-max-distance", str(config.match_max_distance),
                                      "--point-rigid-threshold", str(config.point_rigid_threshold)]
    if workers.remote:  # run elsewhere: waited for on the bus (graph_envs), not started
        specs = [sp for sp in specs if sp.partition("@")[0] not in workers.remote]
        extra = {k: v for k, v in extra.items() if k.partition("@")[0] not in workers.remote}
    return specs, extra
