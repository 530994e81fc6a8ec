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

import argparse
import os
import sys

from common.config import add_dataclass_arguments, dataclass_from_args
from common.service import ServiceRuntime, parse, service_parser
from common.tasks import TASKS
from services.controller.config import ImitationSettings
from services.controller.run_config import ALIVE_TIMEOUT_S, RunConfig, WorkersConfig, rigs_in_use, worker_specs
from services.controller.prepare import check_demo, check_run, prepare_demo


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("controller", "Learn a task by PILQR against running simulator workers (and their graph services).")
    add_run_arguments(parser)

    def build(a) -> RunConfig:
        config = run_config(a)
        if config.graph_chain and not config.demo.endswith(".npz"):
            raise ValueError("cost graph: name the demonstration graph file the graph services read (--demo F.npz; veg imitate "
                             "takes a recording R.mcap)")
        if config.record_demo:
            raise ValueError("--record-demo: veg imitate records the demonstration; veg controller reads the file --demo F.npz")
        check_demo(config)
        return config

    args, config = parse(parser, argv, build)
    from services.controller.app import run_and_report  # scipy, matplotlib: only once the flags are good

    with ServiceRuntime.from_args("controller", args) as rt:
        rt.ready()
        return run_and_report(rt, config, not args.no_progress)


def add_run_arguments(parser: argparse.ArgumentParser, skip: tuple[str, ...] = ()) -> None:
    """The run's flags and the imitation loop's (their defaults the push tasks'; the epilog names each task's departures)."""
    add_dataclass_arguments(parser, RunConfig, skip=skip + ("imitation",))
    add_dataclass_arguments(parser, ImitationSettings)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    departures = [f"{t}: " + ", ".join(f"{k} {v}" for k, v in s.imitation.items()) for t, s in TASKS.items() if s.imitation]
    parser.epilog = ("ImitationSettings' defaults are the push tasks'; these tasks depart from them (common.tasks): "
                     + "; ".join(departures) + ". Flags given win. summary.json records every setting under 'settings'.")


def run_config(a: argparse.Namespace, **fixed) -> RunConfig:
    """The run config of the flags: the loop's settings are the task's (``ImitationSettings.for_task``), then the flags given."""
    task = a.task or RunConfig.task
    imitation = dataclass_from_args(ImitationSettings, a, base=ImitationSettings.for_task(task))
    return dataclass_from_args(RunConfig, a, imitation=imitation, **fixed)


def imitate_main(argv: list[str] | None = None) -> int:
    parser = service_parser("imitate", "Start simulator workers (and their graph services) and learn a task by PILQR over the bus.")
    add_run_arguments(parser, skip=("rigs",))
    add_dataclass_arguments(parser, WorkersConfig)

    def configs(a) -> tuple[RunConfig, WorkersConfig]:
        workers = dataclass_from_args(WorkersConfig, a)
        config = run_config(a, rigs=workers.rigs)
        check_run(config)
        return config, workers

    args, (config, workers) = parse(parser, argv, configs)
    from common.launcher import build_children, launched
    from services.controller.app import run_and_report

    with ServiceRuntime.from_args("controller", args) as rt:
        # Before any work: a second run on these rigs would drive the first's simulators. Peers are
        # found by gossip, one by one: ask once none new has come for 1 s (none at all: 3 s), as veg list.
        rt.bus.wait_peers(3.0, settle=1.0)
        busy = rigs_in_use(rt.bus.alive(timeout=ALIVE_TIMEOUT_S), config.rigs, workers.remote)
        if busy:
            print(f"veg imitate: {busy}", file=sys.stderr)
            return 2
        stages: dict[str, float] = {}
        if config.graph_chain:
            import time

            from services.controller.app import write_stopped_summary

            t0 = time.perf_counter()
            try:
                config, stages = prepare_demo(config, rt.stop, None if args.no_progress else sys.stderr)  # the stages' bars
            except (ValueError, KeyboardInterrupt) as e:  # e.g. the objects model does not see the demonstration's objects
                stopped = isinstance(e, KeyboardInterrupt) or rt.stop.is_set()  # Ctrl-C also ends the stage's own process
                reason = "interrupted" if stopped else f"{type(e).__name__}: {e}"
                write_stopped_summary(config, f"{reason} (preparing the demonstration)", [], [], {}, t0)
                print(f"veg imitate: {reason}", file=sys.stderr)
                return 130 if stopped else 1
        specs, extra = worker_specs(config, workers)
        children = build_children(specs, extra, args.bus_config)
        for c in children:
            c.env = {**c.env, "VEG_LOG": os.environ.get("VEG_LOG", "WARNING")}
        rt.ready()
        with launched(children, max_restarts=workers.worker_restarts, restart_delay_s=0.5, stop_all_on_failure=False, out=sys.stderr) as launcher:
            return run_and_report(rt, config, not args.no_progress, launcher.failure, stages)


if __name__ == "__main__":
    sys.exit(main())
