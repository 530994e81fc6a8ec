"""The demonstration a robot imitates, as the graph service and the controller both read it: one file.

An :class:`ImitationDemo` holds what both ends of the per-step chain need of the demonstration: its
graph sequence resampled to the episode (``attention.DemoPlan``: objects, hand, anchors per step), the
state layout (``nodes.GraphLayout``), the tied edge weights and the ``GraphConfig`` the cost uses, the
gripper and start yaw cloned from the demonstrator, which perception made it, how it was registered
onto the robot scene and, when it came from a recording (``veg demo parse``), the demonstration as
perception saw it frame by frame (``frames``, a ``demo_graph.DemoGraph``: the gripper sequence the
stacking tasks clone, the views point nodes need). The graph service (``veg graph --demo F``) computes
each step's state and cost terms with it; the controller builds its ``GraphCost`` from the same file,
so both agree on the layout by construction. Registration turns the plan, never ``frames``: they stay
as observed.

The file (``FORMAT`` "veg.demonstration", ``VERSION`` 2) is a NumPy ``.npz`` read without pickle: the
plan's arrays (``objects``, ``hand``, ``anchors``, ``apertures``), the frames' arrays prefixed
``frames_``, and one JSON entry ``meta``. Version 1 was two files, read as they were
(``veg.imitation_demo/1``: a plan; ``veg.demo_graph`` version 1: frames only); any other format or a
newer version is refused by name.
``services.controller.oracle.record_groundtruth`` makes one from the simulated hand's demonstration
with ground-truth perception (a NAMED ORACLE).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from common.robot_features import ROBOT_DIM
from common.tasks import ActionSpace, EdgeWeights, get_task
from common.graph import demo_graph
from common.graph.attention import DemoPlan, register_plan
from common.graph.cloning import clone_gripper, clone_yaw
from common.graph.config import GraphConfig
from common.graph.demo_graph import DemoGraph
from common.graph.nodes import GraphLayout

FORMAT = "veg.demonstration"
VERSION = 2
LEGACY_PLAN = "veg.imitation_demo/1"  # version 1's plan-only file
FRAMES = "frames_"  # prefix of the frames' arrays
PLAN_ARRAYS = ("objects", "hand", "anchors", "apertures")


def robot_gripper(task: str, apertures: np.ndarray, anchors: np.ndarray) -> str:
    """The robot's gripper at reset for ``task``: "task" where the policy (or its schedule) drives it
    (stack tasks) or the task's layout holds an object from reset (pour's can), "closed" where the task holds it closed (push-straight-grasped: the robot pushes
    what the person carried, paper 4.1), else cloned from the demonstrator's pinch (``clone_gripper``)."""
    settings = get_task(task)
    if settings.action_space in (ActionSpace.STACK, ActionSpace.POUR):  # the schedule drives it / it holds the can from reset
        return "task"
    if settings.gripper_closed:
        return "closed"
    return clone_gripper(apertures, anchors)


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
    registration: dict | None = None  # how the plan was turned onto the robot scene (registered): by, turn_deg, robot_start; None: not
    frames: DemoGraph | None = None  # the demonstration frame by frame, as perception saw it (veg demo parse); None: a plan only
    timing: dict | None = None  # how the plan was retimed to the robot (:meth:`retimed`): times, reach_steps, ...; None: not

    @property
    def T(self) -> int:
        return int(self.plan.objects.shape[0])

    @property
    def dim(self) -> int:
        """Length of the controller's state: robot features + graph part."""
        return self.layout.start + self.layout.dim

    def frame_indices(self) -> np.ndarray | None:
        """(T,) per episode step the demonstration frame it imitates (nearest in time; through the
        retiming when there is one); None without frames."""
        if self.frames is None:
            return None
        stamps = np.asarray(self.frames.stamps, float)
        times = np.asarray(self.timing["times"], float) if self.timing else np.arange(self.T, dtype=float)
        q = stamps[0] + times / max(self.T - 1, 1) * (stamps[-1] - stamps[0])
        return np.abs(stamps[None, :] - q[:, None]).argmin(axis=1)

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

    def retimed(self, grip_start: np.ndarray, speed: float | None = None) -> ImitationDemo:
        """This registered demonstration on the time axis the robot can follow from its grip point at
        reset ``grip_start`` (table frame; proprioception) at ``speed`` m per step (None:
        ``timing.SPEED_SHARE`` of the task's per-step limit; ``common.graph.timing``): the plan
        retimed, the times kept in :attr:`timing` for the gripper schedule (``common.gripper.episode_states(times=...)``). The hand is placed in the robot scene
        by the registration's start position of the plan's first anchor. A task that holds the gripper
        closed (push-straight-grasped) keeps the demonstration's clock: its robot pushes what the hand
        carried and is never where the hand is (retimed, seed 101 ended 8.3 cm off; not, 3.1 cm). Pour holds
        the can from reset: only the hand's turns are slowed to what the wrist can follow
        (``timing.turn_times``; the hand tips the can 25 degrees a frame, the wrist turns 14 a step)."""
        from common.graph.timing import (SPEED_SHARE, engaged_steps, feasible_times, hand_shift, hand_turns, pinch_points, retime_plan,
                                         turn_times)

        if self.registration is None:
            raise ValueError("retime: the demonstration is not registered onto the robot scene yet")
        if self.timing is not None:
            raise ValueError("retime: the demonstration is retimed already")
        task = get_task(self.task)
        speed = SPEED_SHARE * task.max_translation if speed is None else speed
        robot_start = self.registration["robot_start"]
        order = [n for n in self.plan.anchor_order() + self.plan.names if n in robot_start]
        if not order:
            raise ValueError(f"retime: no object of the plan {list(self.plan.names)} in the registration's robot start")
        if task.action_space is ActionSpace.POUR:  # it holds the can from reset: only the hand's turns, no faster than the wrist can
            moves = np.linalg.norm(np.diff(pinch_points(self.plan), axis=0), axis=1)
            times, reach = turn_times(hand_turns(self.plan), SPEED_SHARE * task.max_rotation, moves, speed), 0.0
        elif task.gripper_closed:  # the robot pushes what the hand carried: it is never where the hand is
            times, reach = np.arange(self.T, dtype=float), 0.0
        else:
            shift = hand_shift(self.plan, order[0], robot_start)  # the hand into the robot scene
            times, reach = feasible_times(pinch_points(self.plan) + shift, np.asarray(grip_start, float), speed, engaged_steps(self.plan))
        note = {"reach_steps": reach, "speed_m": round(float(speed), 5), "by": order[0],
                **({"turn_rad": round(SPEED_SHARE * task.max_rotation, 4)} if task.action_space is ActionSpace.POUR else {}),
                "grip_start": [round(float(v), 5) for v in grip_start], "times": [round(float(v), 4) for v in times],
                "changed": bool(np.any(times != np.arange(self.T)))}
        apertures = None
        if self.apertures is not None:
            apertures = np.interp(times, np.arange(self.T, dtype=float), np.asarray(self.apertures, float))
        return replace(self, plan=retime_plan(self.plan, times), apertures=apertures, timing=note)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        if path.suffix != ".npz":
            raise ValueError(f"{path}: a demonstration file's name ends in .npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"format": FORMAT, "version": VERSION, "task": self.task, "perception": self.perception, "seed": self.seed,
                "names": list(self.plan.names), "layout": {"objects": list(self.layout.objects), "anchors": list(self.layout.anchors),
                                                           "wrist_edge": self.layout.wrist_edge, "start": self.layout.start},
                "weights": asdict(self.weights), "config": asdict(self.config), "gripper": self.gripper, "yaw": self.yaw,
                "registration": self.registration, "timing": self.timing}
        arrays = {"objects": self.plan.objects, "hand": self.plan.hand, "anchors": self.plan.anchors,
                  "apertures": np.zeros(0) if self.apertures is None else self.apertures}
        if self.frames is not None:
            meta["frames"], frame_arrays = self.frames.to_arrays()
            arrays.update({FRAMES + k: v for k, v in frame_arrays.items()})
        with open(path, "wb") as f:
            np.savez_compressed(f, meta=np.array(json.dumps(meta)), **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> ImitationDemo:
        """ValueError naming the file and the problem (OSError when it cannot be read)."""
        path = Path(path)
        if not path.is_file():
            raise OSError(f"demonstration {path}: no such file (veg demo parse, or veg imitate, writes one)")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
            meta = json.loads(str(data.pop("meta")))
        except (KeyError, ValueError, OSError, json.JSONDecodeError) as e:
            raise ValueError(f"demonstration {path}: not a {FORMAT} file ({e})") from None
        fmt = meta.get("format") if isinstance(meta, dict) else None
        if fmt == demo_graph.LEGACY_FORMAT:  # version 1's frames-only file (veg demo parse): resampled here
            return cls.from_frames(demo_graph.load_legacy(path, meta, data))
        if fmt == LEGACY_PLAN:
            meta = {**meta, "version": 1}
        elif fmt != FORMAT:
            raise ValueError(f"demonstration {path}: format {fmt!r}, expected {FORMAT!r}")
        elif not isinstance(meta.get("version"), int) or meta["version"] > VERSION:
            raise ValueError(f"demonstration {path}: {FORMAT} version {meta.get('version')!r}; this code reads up to version {VERSION}")
        try:
            arrays = {k: data[k] for k in PLAN_ARRAYS}
            get_task(meta["task"])
            plan = DemoPlan(tuple(meta["names"]), arrays["objects"], arrays["hand"], arrays["anchors"].astype(bool))
            lay = meta["layout"]
            layout = GraphLayout(tuple(lay["objects"]), tuple(lay["anchors"]), bool(lay["wrist_edge"]), int(lay["start"]))
            frames = None
            if "frames" in meta:
                frames = demo_graph.from_arrays(meta["frames"], {k[len(FRAMES):]: v for k, v in data.items() if k.startswith(FRAMES)},
                                                f"demonstration {path}")
            out = cls(meta["task"], meta["perception"], int(meta["seed"]), plan, layout, EdgeWeights(**meta["weights"]),
                      GraphConfig.from_dict(meta["config"]), meta["gripper"], meta["yaw"], arrays["apertures"] if arrays["apertures"].size else None,
                      meta.get("registration"), frames, meta.get("timing"))
        except (KeyError, TypeError) as e:
            raise ValueError(f"demonstration {path}: missing or malformed entry {e}") from None
        T = out.T
        if plan.hand.shape != (T, 3, 3) or plan.anchors.shape != plan.objects.shape[:2] or plan.objects.shape[1:] != (len(plan.names), 3):
            raise ValueError(f"demonstration {path}: arrays of inconsistent shapes")
        if T != get_task(out.task).episode_length:
            raise ValueError(f"demonstration {path}: {T} steps, task {out.task} has {get_task(out.task).episode_length}")
        return out

    @classmethod
    def from_frames(cls, dg: DemoGraph) -> ImitationDemo:
        """The demonstration frame by frame (``veg demo parse``'s ``DemoGraph``) as the robot imitates it:
        resampled to the task's episode (``DemoGraph.plan``), its layout after the robot features, the
        task's edge weights, the gripper and start yaw cloned from the demonstrator's pinch
        (``clone_gripper``, ``clone_yaw``); its perception is the frames'; the frames travel with it."""
        task = dg.meta.get("task", "")
        settings = get_task(task)
        T = settings.episode_length
        config = dg.config
        p = dg.plan(T, config)
        layout = dg.layout(p, ROBOT_DIM)
        q = dg.stamps[0] + np.arange(T) / max(T - 1, 1) * (dg.stamps[-1] - dg.stamps[0])
        seen = np.isfinite(dg.aperture)  # gaps bridged from the readings around them; none at all: unknown
        apertures = np.interp(q, dg.stamps[seen], dg.aperture[seen]) if seen.any() else np.full(T, np.nan)
        gripper = robot_gripper(task, apertures, p.anchors)
        yaw = clone_yaw(p.hand, p.anchors) if settings.action_space is not ActionSpace.POUR else np.nan  # pour: the hand is not pointing down
        return cls(task, dg.meta["perception"], int(dg.meta.get("seed", 0)), p, layout, settings.edge_weights, config, gripper,
                   yaw if np.isfinite(yaw) else None, apertures, None, dg)
