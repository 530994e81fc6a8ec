"""The imitation's demonstration as the graph service and the controller both read it: one file.

A ``ImitationDemo`` holds what both ends of the per-step chain need of the demonstration: its graph
sequence resampled to the episode (``attention.DemoPlan``: objects, hand, anchors per step), the
state layout (``nodes.GraphLayout``), the tied edge weights and the ``GraphConfig`` the cost uses,
the gripper and start yaw cloned from the demonstrator, and which perception made it. The graph
service (``veg graph --demo F``) computes each step's state and cost terms with it; the controller
builds its ``GraphCost`` from the same file, so both agree on the layout by construction.

Files are ``.npz``: the arrays, and one JSON entry ``meta`` for the rest.

``services.controller.oracle.record_groundtruth`` makes one from the simulated hand's
demonstration with ground-truth perception (a NAMED ORACLE). ``load`` also reads ``veg demo
parse``'s files (``demo_graph.py``: the demonstration through the learned
services, or its ground truth), resampled to the episode here (``from_parsed``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from common.robot_features import ROBOT_DIM
from common.tasks import ActionSpace, EdgeWeights, get_task
from common.graph.attention import DemoPlan, register_plan
from common.graph.cloning import clone_gripper, clone_yaw
from common.graph.config import GraphConfig
from common.graph.nodes import GraphLayout

FORMAT = "veg.imitation_demo/1"
PARSED = "veg.demo_graph"  # veg demo parse's files (common/graph/demo_graph.py), read by ImitationDemo.load too


@dataclass(frozen=True)
class ImitationDemo:
    task: str
    perception: str  # "groundtruth" (named oracle) or the learned services'
    seed: int
    plan: DemoPlan
    layout: GraphLayout
    weights: EdgeWeights
    config: GraphConfig
    gripper: str = "task"  # the robot's gripper cloned from the demonstration: "open", "closed" or "task"
    yaw: float | None = None  # the robot's start yaw cloned from the demonstrator's pinch (None: the task's)
    apertures: np.ndarray | None = None  # (T,) thumb-index distance per step (m)
    registration: dict | None = None  # how the plan was turned onto the robot scene (register.py): by, turn_deg, robot_start; None: not

    @property
    def T(self) -> int:
        return int(self.plan.objects.shape[0])

    @property
    def dim(self) -> int:
        """Length of the controller's state: robot features + graph part."""
        return self.layout.start + self.layout.dim

    def cost(self, action_weight: float = 1e-3):
        """The controller's cost: ``GraphCost`` on this demonstration."""
        from common.graph.cost import GraphCost

        return GraphCost(self.layout, self.plan, self.weights, self.config, action_weight)

    def robot_variation(self, variation: dict | None = None) -> dict:
        """The scene variation of the robot's resets: ``variation`` with the cloned gripper (unless the
        task has a gripper action) and start yaw, where ``variation`` does not name them."""
        out = dict(variation or {})
        if self.gripper != "task":
            out.setdefault("robot_gripper", self.gripper)
        if self.yaw is not None:
            out.setdefault("robot_yaw", self.yaw)
        return out

    def registered(self, robot_start: Mapping[str, np.ndarray], by: str) -> tuple[ImitationDemo, float]:
        """This demonstration turned about the vertical onto the robot scene's start arrangement
        ``robot_start`` ({object name: table-frame position at reset}; ``attention.register_plan``),
        the cloned start yaw with it; ``by`` names where those positions came from (``learned``, or
        ``groundtruth`` for the named oracle) in :attr:`registration`. Returns it and the turn (rad)."""
        shared = [n for n in self.plan.names if n in robot_start and np.all(np.isfinite(robot_start[n]))]
        if len(shared) < 2:
            raise ValueError(f"registration: the robot scene's start shows {sorted(robot_start) or 'no object'}; "
                             f"it needs at least two of the demonstration's objects {list(self.plan.names)}")
        plan, ang = register_plan(self.plan, {n: np.asarray(robot_start[n], float) for n in shared})
        yaw = None if self.yaw is None else float((self.yaw + ang + np.pi / 2) % np.pi - np.pi / 2)
        note = {"by": by, "turn_deg": round(float(np.degrees(ang)), 3),
                "robot_start": {n: [round(float(v), 5) for v in np.asarray(robot_start[n], float)] for n in shared}}
        return replace(self, plan=plan, yaw=yaw, registration=note), ang

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"format": FORMAT, "task": self.task, "perception": self.perception, "seed": self.seed,
                "names": list(self.plan.names), "layout": {"objects": list(self.layout.objects), "anchors": list(self.layout.anchors),
                                                           "wrist_edge": self.layout.wrist_edge, "start": self.layout.start},
                "weights": asdict(self.weights), "config": asdict(self.config), "gripper": self.gripper, "yaw": self.yaw,
                "registration": self.registration}
        with open(path, "wb") as f:
            np.savez(f, objects=self.plan.objects, hand=self.plan.hand, anchors=self.plan.anchors,
                     apertures=np.zeros(0) if self.apertures is None else self.apertures, meta=np.array(json.dumps(meta)))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "ImitationDemo":
        """ValueError naming the file and the problem (OSError when it cannot be read)."""
        path = Path(path)
        if not path.is_file():
            raise OSError(f"demonstration graph {path}: no such file (veg imitate --perception groundtruth writes one)")
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                if meta.get("format") == PARSED:  # veg demo parse's file: resampled here
                    return cls.from_parsed(path)
                arrays = {k: z[k] for k in ("objects", "hand", "anchors", "apertures")}
        except (KeyError, ValueError, json.JSONDecodeError) as e:
            raise ValueError(f"demonstration graph {path}: not a {FORMAT} file ({e})") from None
        if meta.get("format") != FORMAT:
            raise ValueError(f"demonstration graph {path}: format {meta.get('format')!r}, expected {FORMAT!r}")
        try:
            get_task(meta["task"])
            plan = DemoPlan(tuple(meta["names"]), arrays["objects"], arrays["hand"], arrays["anchors"].astype(bool))
            lay = meta["layout"]
            layout = GraphLayout(tuple(lay["objects"]), tuple(lay["anchors"]), bool(lay["wrist_edge"]), int(lay["start"]))
            out = cls(meta["task"], meta["perception"], int(meta["seed"]), plan, layout, EdgeWeights(**meta["weights"]),
                      GraphConfig.from_dict(meta["config"]), meta["gripper"], meta["yaw"], arrays["apertures"] if arrays["apertures"].size else None,
                      meta.get("registration"))
        except (KeyError, TypeError) as e:
            raise ValueError(f"demonstration graph {path}: missing or malformed entry {e}") from None
        T = out.T
        if plan.hand.shape != (T, 3, 3) or plan.anchors.shape != plan.objects.shape[:2] or plan.objects.shape[1:] != (len(plan.names), 3):
            raise ValueError(f"demonstration graph {path}: arrays of inconsistent shapes")
        if T != get_task(out.task).episode_length:
            raise ValueError(f"demonstration graph {path}: {T} steps, task {out.task} has {get_task(out.task).episode_length}")
        return out


    @classmethod
    def from_parsed(cls, path: str | Path) -> "ImitationDemo":
        """A ``veg demo parse`` file (``demo_graph.DemoGraph``) as the imitation's demonstration: resampled to
        the task's episode (``DemoGraph.plan``), its layout after the robot features, the task's edge weights, the
        gripper and start yaw cloned from the demonstrator's pinch by the oracle harness's functions
        (``clone_gripper``, ``clone_yaw``); its perception is the file's."""
        from common.graph import demo_graph

        dg = demo_graph.load(path)
        task = dg.meta.get("task", "")
        settings = get_task(task)
        T = settings.episode_length
        config = dg.config
        p = dg.plan(T, config)
        layout = dg.layout(p, ROBOT_DIM)
        q = dg.stamps[0] + np.arange(T) / max(T - 1, 1) * (dg.stamps[-1] - dg.stamps[0])
        apertures = np.interp(q, dg.stamps, np.nan_to_num(dg.aperture, nan=np.inf))
        gripper = "task" if settings.action_space is ActionSpace.STACK else clone_gripper(apertures, p.anchors)
        yaw = clone_yaw(p.hand, p.anchors)
        return cls(task, dg.meta["perception"], int(dg.meta.get("seed", 0)), p, layout, settings.edge_weights, config, gripper,
                   yaw if np.isfinite(yaw) else None, apertures)
