"""A run's detector, trained for its demonstration (``veg train objects --for-demo``, which ``veg imitate`` runs):

* ``--for-demo R.mcap`` (:func:`train_for_recording`): the recording's first frame against the
  simulator's picture of the same workspace emptied, and the run's robot scene; the objects named
  by the task's nominal layout (:func:`named_by_layout`), fragments of one object merged;
* ``--for-demo D.npz`` (:func:`train_for_demonstration`): the simulator's demonstration scene of the
  file's task and seed and the robot scene; the objects named by where the file has them at its
  start (:func:`names_by_position`).

No simulator pose is read for either: the names come from the layout or the demonstration file.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

from common import training
from common.messages import RGBDFrame
from services.objects import proposals as pr
from services.objects.config import ProposalConfig, TrainConfig
from services.objects.fitting import TrainingScene, train_and_save
from services.objects.frames import load_frame, rig_scenes

log = logging.getLogger("veg.objects.train")

def names_by_position(props: list, frame: RGBDFrame, named: dict[str, np.ndarray], max_distance: float = 0.05) -> tuple[str, ...]:
    """The names of ``named`` (a table-frame position per object in this scene: a demonstration
    graph's first step) in the order ``--names`` takes them (left to right by image column), by
    matching each proposal's centroid to the nearest named position (Hungarian, on xy). ValueError
    when the counts differ or a match is farther than ``max_distance`` (m), naming the objects."""
    from scipy.optimize import linear_sum_assignment

    from services.objects.geometry import centroid

    order = pr.left_to_right(props)
    names = list(named)
    if len(order) != len(names):
        raise ValueError(f"background subtraction found {len(order)} objects where the demonstration has {len(names)} "
                         f"({', '.join(names)}); name them yourself: veg train objects --names ...")
    c = frame.calibration
    found = []
    for p in order:
        xyz = centroid(p.mask, frame.depth_m(), c.K, c.pose)
        found.append(np.full(3, np.inf) if xyz is None else xyz)
    cost = np.array([[np.linalg.norm(f[:2] - np.asarray(named[n], float)[:2]) for n in names] for f in found])
    rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e6))
    far = [f"{names[j]} ({cost[i, j] * 100:.1f} cm)" for i, j in zip(rows, cols) if cost[i, j] > max_distance]
    if far:
        raise ValueError(f"no object found where the demonstration has {', '.join(far)}; name them yourself: veg train objects --names ...")
    return tuple(names[j] for _, j in sorted(zip(rows, cols)))


def train_for_demonstration(task: str, demo_seed: int, demo_variation: dict | None, demo_start: dict[str, np.ndarray],
                            robot_seed: int, robot_variation: dict | None, cfg: TrainConfig, camera: str = "front"
                            ) -> tuple[Path, training.TrainStats, list[str]]:
    """The per-scene detector of a run (``veg imitate`` without ``--objects-model``): trained on the
    simulator's demonstration scene and the run's robot scene (each with its empty workspace, as
    ``veg train objects --sim``), the objects named by where the demonstration graph has them at
    its start (``names_by_position``) instead of by hand."""
    scenes = rig_scenes(task, [("demo", demo_seed, demo_variation), ("robot", robot_seed, robot_variation)], camera)
    proposal = ProposalConfig(grabcut=cfg.grabcut)
    names = names_by_position(pr.propose(scenes[0].frame, scenes[0].empty, proposal, 0), scenes[0].frame, demo_start)
    return train_and_save(scenes, replace(cfg, names=names), proposal)


def named_by_layout(props: list, frame: RGBDFrame, named: dict[str, np.ndarray], max_distance: float) -> list:
    """Scene 1's proposals named by a task's nominal layout (``named``: object name -> table-frame xy):
    each proposal takes the name of the nearest place within ``max_distance`` (m); the fragments of
    one object (a held block that the fingers cut in two) are merged into one proposal; one near no
    place (clutter, a distractor) is left out. ValueError naming the objects no proposal is near."""
    from services.objects.geometry import centroid

    c = frame.calibration
    names = list(named)
    parts: dict[str, list] = {n: [] for n in names}
    for p in props:
        xyz = centroid(p.mask, frame.depth_m(), c.K, c.pose)
        if xyz is None:
            continue
        d = [float(np.linalg.norm(np.asarray(xyz[:2]) - np.asarray(named[n], float)[:2])) for n in names]
        k = int(np.argmin(d))
        if d[k] <= max_distance:
            parts[names[k]].append(p)
        else:
            log.info("a proposal of %d pixels at %s is near none of the task's objects: left out (clutter?)", p.area, np.round(xyz[:2], 3).tolist())
    missing = [n for n in names if not parts[n]]
    if missing:
        raise ValueError(f"background subtraction found nothing within {max_distance * 100:.0f} cm of where the task lays out "
                         f"{', '.join(missing)}; train the detector yourself: veg train objects --scene ... --names ...")
    out = []
    for n in names:
        mask = np.logical_or.reduce([q.mask for q in parts[n]])
        if len(parts[n]) > 1:
            log.info("%s: %d fragments merged into one proposal (an occluding hand or gripper cuts it)", n, len(parts[n]))
        out.append(pr.Proposal(n, mask, pr.mask_box(mask), pr.histogram(frame.color.data, mask), 0))
    return pr.left_to_right(out)


def train_for_recording(recording: str | Path, robot_seed: int, robot_variation: dict | None, cfg: TrainConfig,
                        camera: str = "front") -> tuple[Path, training.TrainStats, list[str]]:
    """The per-scene detector of a run imitating a recorded demonstration (``veg imitate --demo R.mcap``).

    Scene 1 is the recording's own first frame of ``camera`` (the objects where the demonstration
    starts) with the simulator's picture of the same workspace emptied of its objects (as a user
    takes one of the empty table; the recording's ``veg.run`` seed and variation say which);
    scene 2 is the run's robot scene. The objects are named by position: each proposal takes the
    name of the task's object whose nominal place (``layout_positions``, before a seed perturbs
    it) is nearest, so no ``--names`` are typed and no simulator pose is read."""
    from services.objects.simscenes import training_pair
    from services.sim.api import SimNode, layout_positions

    from common.recording.info import demonstration_run

    run = demonstration_run(recording)
    frame = load_frame(str(recording), camera)
    with SimNode() as node:
        _full, empty, bare, _truth = training_pair(node, run["task"], run["seed"], "demo", run["variation"] or None, camera=camera)
        named = {node.scene.roles[role]: xy for role, xy in layout_positions(run["task"]).items() if role in node.scene.roles}
        full_r, empty_r, bare_r, _ = training_pair(node, run["task"], robot_seed, "robot", robot_variation, camera=camera)
    scenes = [TrainingScene(frame, empty, bare), TrainingScene(full_r, empty_r, bare_r)]
    proposal = ProposalConfig(grabcut=cfg.grabcut)
    first = named_by_layout(pr.propose(frame, empty, proposal, 0), frame, named, LAYOUT_NAMING_M)
    return train_and_save(scenes, replace(cfg, names=tuple(p.name for p in first)), proposal, first=first)


# a proposal named by a task's nominal layout: within the start perturbation (3 cm radius by default) plus the
# object's own footprint, and well short of half the 21 cm or more between two objects of a layout
LAYOUT_NAMING_M = 0.09


def for_demo_arguments(args, cfg: TrainConfig) -> tuple:
    """(task, demo seed, demo variation, demo start, robot seed, robot variation) of ``--for-demo``; ValueError / OSError
    naming the flag."""
    from common.graph.demo import ImitationDemo
    from services.objects.locate import parse_variation

    if args.robot_seed is None or args.robot_seed < 0:
        raise ValueError("--for-demo needs --robot-seed S (the run's robot scene, S >= 0)")
    if cfg.names:
        raise ValueError("--for-demo names the objects by where the demonstration has them; leave --names out")
    demo_variation = parse_variation("--demo-variation", args.demo_variation or "{}")
    robot_variation = parse_variation("--robot-variation", args.robot_variation or "{}")
    if Path(args.for_demo).suffix == ".mcap":
        if args.demo_variation is not None:
            raise ValueError("--demo-variation: a recording names its own scene (veg.run); leave it out with --for-demo R.mcap")
        from common.recording.info import demonstration_run

        run = demonstration_run(args.for_demo)
        load_frame(args.for_demo, args.camera)  # its camera's frames are there
        return {"task": run["task"], "robot_variation": robot_variation or None}
    demo = ImitationDemo.load(args.for_demo)
    start = {n: demo.plan.objects[0, i] for i, n in enumerate(demo.plan.names)}
    return demo.task, demo.seed, demo_variation or None, start, args.robot_seed, robot_variation or None
