"""``veg controller`` and ``veg imitate``: PILQR over the bus (wiring of services/controller/app.py).

``veg controller --task T --rigs robot-0,robot-1`` learns against simulator workers that are
already running. ``veg imitate --task T --workers 2`` starts the workers itself, as separate
processes, then does the same, and stops them at the end. The run and its outputs: app.py.
"""

from __future__ import annotations

import os
import shlex
import sys

from common.config import add_dataclass_arguments, dataclass_from_args
from common.service import ServiceRuntime, parse, service_parser
from services.controller.config import RunConfig, WorkersConfig


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("controller", "Learn a task by PILQR against running simulator workers.")
    add_dataclass_arguments(parser, RunConfig)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args, config = parse(parser, argv, lambda a: dataclass_from_args(RunConfig, a))
    from services.controller.app import run_and_report  # scipy, matplotlib: only once the flags are good

    with ServiceRuntime.from_args("controller", args) as rt:
        rt.ready()
        return run_and_report(rt, config, not args.no_progress)


def imitate_main(argv: list[str] | None = None) -> int:
    parser = service_parser("imitate", "Start simulator workers and learn a task by PILQR over the bus.")
    add_dataclass_arguments(parser, RunConfig, skip=("rigs",))
    add_dataclass_arguments(parser, WorkersConfig)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")

    def configs(a) -> tuple[RunConfig, WorkersConfig]:
        workers = dataclass_from_args(WorkersConfig, a)
        return dataclass_from_args(RunConfig, a, rigs=workers.rigs), workers

    args, (config, workers) = parse(parser, argv, configs)
    from common.launcher import build_children, launched
    from services.controller.app import run_and_report

    extra = shlex.split(workers.sim_args)
    children = build_children([f"sim@{rig}" for rig in config.rigs], {f"sim@{rig}": extra for rig in config.rigs}, args.bus_config)
    for c in children:
        c.env = {**c.env, "VEG_LOG": os.environ.get("VEG_LOG", "WARNING")}
    with ServiceRuntime.from_args("controller", args) as rt:
        rt.ready()
        with launched(children, max_restarts=workers.worker_restarts, restart_delay_s=0.5, stop_all_on_failure=False, out=sys.stderr) as launcher:
            return run_and_report(rt, config, not args.no_progress, launcher.failure)


if __name__ == "__main__":
    sys.exit(main())
