"""``veg controller`` and ``veg imitate``: PILQR over the bus (wiring of services/controller/app.py).

``veg controller --task T --rigs robot-0,robot-1 --demo D.npz`` learns against simulator workers
and graph services that are already running. ``veg imitate --task T --workers 2`` starts them
itself, as separate processes (per worker: ``sim@robot-i``, ``graph@robot-i`` and, with learned
perception, ``objects@robot-i``), then does the same, and stops them at the end. With
``--perception groundtruth`` (a NAMED ORACLE) the simulators publish the object nodes from ground
truth and, without ``--demo``, the demonstration graph is recorded first from the simulated hand's
ground truth (``<out>/imitation_demo.npz``). ``--cost stand-in`` runs the loop on the stand-in cost
(tests of the loop only: no graph, no perception). The run and its outputs: app.py.
"""

from __future__ import annotations

import os
import shlex
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from common.config import add_dataclass_arguments, dataclass_from_args
from common.service import ServiceRuntime, parse, service_parser
from services.controller.config import RunConfig, WorkersConfig, rigs_in_use


def _check_demo(config: RunConfig) -> None:
    """A given demonstration graph file must load, be of the run's task and, for a task with a
    gripper action and no ``--gripper-schedule``, carry the gripper sequence (exit 2 otherwise)."""
    if config.cost == "graph" and config.demo:
        from services.controller.config import resolve_gripper
        from services.graph.demo import ImitationDemo

        demo = ImitationDemo.load(config.demo)
        if demo.task != config.task:
            raise ValueError(f"demo {config.demo}: a demonstration of {demo.task}, the run's task is {config.task}")
        resolve_gripper(config)


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("controller", "Learn a task by PILQR against running simulator workers (and their graph services).")
    add_dataclass_arguments(parser, RunConfig)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")

    def build(a) -> RunConfig:
        config = dataclass_from_args(RunConfig, a)
        if config.cost == "graph" and not config.demo:
            raise ValueError("cost graph: name the demonstration graph file the graph services read (--demo F.npz)")
        _check_demo(config)
        return config

    args, config = parse(parser, argv, build)
    from services.controller.app import run_and_report  # scipy, matplotlib: only once the flags are good

    with ServiceRuntime.from_args("controller", args) as rt:
        rt.ready()
        return run_and_report(rt, config, not args.no_progress)


def worker_specs(config: RunConfig, workers: WorkersConfig) -> tuple[list[str], dict[str, list[str]]]:
    """The processes ``veg imitate`` starts, and their flags."""
    specs, extra = [], {}
    sim = shlex.split(workers.sim_args)
    for rig in config.rigs:
        specs.append(f"sim@{rig}")
        extra[f"sim@{rig}"] = sim + (["--perception", "groundtruth"] if config.cost == "graph" and config.perception == "groundtruth" else [])
        if config.cost != "graph":
            continue
        if config.perception == "learned":
            specs.append(f"objects@{rig}")
            extra[f"objects@{rig}"] = ["--model", config.objects_model, "--camera", config.camera]
        specs.append(f"graph@{rig}")
        extra[f"graph@{rig}"] = ["--demo", config.demo, "--perception", config.perception, "--camera", config.camera]
    return specs, extra


def prepare_demo(config: RunConfig) -> tuple[RunConfig, dict[str, float]]:
    """The demonstration graph of the run, registered onto its robot scene, in ``<out>/imitation_demo.npz``.

    Ground-truth perception (a NAMED ORACLE) without ``--demo``: the simulated hand's demonstration
    recorded and registered from ground truth (``record_groundtruth``). Learned perception: the
    ``--demo`` file (``veg demo parse``'s or an imitation demo) or, with ``--demo-groundtruth`` (opt-in),
    the simulated hand's demonstration recorded from ground truth (named oracle, the demonstration side only, said so),
    then registered onto the robot scene from what the objects model sees in the run's reset frame
    (``register.perceived_start``), never from the simulator's poses."""
    import time

    from services.graph.demo import ImitationDemo, record_groundtruth

    def say(m: str) -> None:
        print(f"veg imitate: {m}", file=sys.stderr)

    t0 = time.perf_counter()
    path = Path(config.out_dir) / "imitation_demo.npz"
    if config.perception == "groundtruth":
        if config.demo:
            return config, {}
        say(f"recording the demonstration of {config.task} with ground-truth perception (named oracle) -> {path}")
        record_groundtruth(config.task, config.seed, log=say).save(path)
        return replace(config, demo=str(path)), {"demo": time.perf_counter() - t0}
    from services.graph.register import perceived_start, register

    stages: dict[str, float] = {}
    if config.demo:
        demo = ImitationDemo.load(config.demo)
    else:
        say(f"recording the demonstration of {config.task} with ground-truth perception (a NAMED ORACLE, the demonstration side "
            "only; the robot side's perception is learned)")
        demo = record_groundtruth(config.task, config.seed, align=False)
    stages["demo"] = time.perf_counter() - t0
    robot_variation = demo.robot_variation(config.variation)
    if not config.objects_model:  # the per-scene detector, trained here (checked at the flags: only without --demo)
        from services.graph import oracle_imitation as oi
        from services.objects.config import TrainConfig
        from services.objects.train import train_for_demonstration

        t2 = time.perf_counter()
        model = Path(config.out_dir) / "objects.pt"
        say(f"no --objects-model: training the objects detector of this run's scenes (background subtraction of the "
            f"demonstration's and the robot's scenes, as veg train objects --sim) -> {model}")
        _, stats, names = train_for_demonstration(
            config.task, demo.seed, oi.OracleRun(task=config.task, seed=config.seed).demo_variation,
            {n: demo.plan.objects[0, i] for i, n in enumerate(demo.plan.names)}, config.seed, robot_variation,
            TrainConfig(out=str(model)), camera=config.camera)
        say(f"objects detector {', '.join(names)}: {stats.steps} steps in {stats.seconds:.0f} s -> {model}")
        config = replace(config, objects_model=str(model))
        stages["objects_train"] = time.perf_counter() - t2
    t1 = time.perf_counter()
    start = perceived_start(config.objects_model, config.task, config.seed, robot_variation, config.camera)
    demo, turned = register(demo, start, "learned")
    say(f"demonstration ({demo.perception} perception) turned by {np.degrees(turned):.1f} deg onto the robot scene as the objects "
        f"model {config.objects_model} sees it at reset ({', '.join(f'{n} {np.round(v, 3).tolist()}' for n, v in start.items())}) -> {path}")
    demo.save(path)
    stages["register"] = time.perf_counter() - t1
    return replace(config, demo=str(path)), stages


def imitate_main(argv: list[str] | None = None) -> int:
    parser = service_parser("imitate", "Start simulator workers (and their graph services) and learn a task by PILQR over the bus.")
    add_dataclass_arguments(parser, RunConfig, skip=("rigs",))
    add_dataclass_arguments(parser, WorkersConfig)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")

    def configs(a) -> tuple[RunConfig, WorkersConfig]:
        workers = dataclass_from_args(WorkersConfig, a)
        config = dataclass_from_args(RunConfig, a, rigs=workers.rigs)
        if config.cost == "graph" and config.perception == "learned" and not config.demo and not config.demo_groundtruth:
            raise ValueError("learned perception needs the demonstration's graph: --demo D.npz (veg demo record --task T --out R.mcap, "
                             "then veg demo parse R.mcap --out D.npz); or --demo-groundtruth, the simulated hand's demonstration from "
                             "ground truth (a NAMED ORACLE for the demonstration side only)")
        if config.demo and config.demo_groundtruth:
            raise ValueError("--demo and --demo-groundtruth: give one of them")
        if config.cost == "graph" and config.perception == "learned" and config.demo and not config.objects_model:
            raise ValueError("learned perception with --demo: name the objects service's model (--objects-model M.pt, veg train objects "
                             "--names <the demonstration's objects>); with --demo-groundtruth instead of --demo the simulated hand's demonstration "
                             "is recorded from ground truth (a named oracle, the demonstration side only) and the detector trained for the run")
        if config.objects_model and not Path(config.objects_model).is_file():
            raise OSError(f"objects_model {config.objects_model}: no such file")
        _check_demo(config)
        if config.cost == "graph" and not config.demo:
            from services.graph.oracle_imitation import ROLES  # the tasks whose demonstration it can record

            if config.task not in ROLES:
                raise ValueError(f"task {config.task}: the ground-truth demonstration graph is recorded for {', '.join(ROLES)} "
                                 "only; name one with --demo F.npz")
        return config, workers

    args, (config, workers) = parse(parser, argv, configs)
    from common.launcher import build_children, launched
    from services.controller.app import run_and_report

    with ServiceRuntime.from_args("controller", args) as rt:
        # Before any work: a second run on these rigs would drive the first's simulators. Peers are
        # found by gossip, one by one: ask once none new has come for 1 s (none at all: 3 s), as veg list.
        rt.bus.wait_peers(3.0, settle=1.0)
        busy = rigs_in_use(rt.bus.alive(), config.rigs)
        if busy:
            print(f"veg imitate: {busy}", file=sys.stderr)
            return 2
        stages: dict[str, float] = {}
        if config.cost == "graph":
            try:
                config, stages = prepare_demo(config)
            except ValueError as e:  # e.g. the objects model does not see the demonstration's objects in the robot scene
                print(f"veg imitate: {e}", file=sys.stderr)
                return 1
        specs, extra = worker_specs(config, workers)
        children = build_children(specs, extra, args.bus_config)
        for c in children:
            c.env = {**c.env, "VEG_LOG": os.environ.get("VEG_LOG", "WARNING")}
        rt.ready()
        with launched(children, max_restarts=workers.worker_restarts, restart_delay_s=0.5, stop_all_on_failure=False, out=sys.stderr) as launcher:
            return run_and_report(rt, config, not args.no_progress, launcher.failure, stages)


if __name__ == "__main__":
    sys.exit(main())
