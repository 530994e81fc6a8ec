"""``veg sim``: the simulated workspace as a Zenoh service (wiring of services/sim/service.py).

    veg sim                              # waits for a reset over RPC (veg imitate, veg demo record do that)
    veg sim --task push-straight         # starts an episode of the task at once, so frames and state are out
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator

from common import keys
from common.config import add_dataclass_arguments, dataclass_from_args
from common.messages import Action, Episode, HandKeypoints, ObjectDetections, ResetRequest, RGBDFrame
from common.procedures import SIM
from common.service import ServiceRuntime, parse, service_parser
from common.tasks import TASKS, get_task
from services.sim.config import SimConfig, SimServiceConfig



@contextlib.contextmanager
def quiet_fds(*fds: int) -> Iterator[None]:
    """Send C-level output on ``fds`` to /dev/null: pybullet's build banner goes to fd 2 when it is
    imported, its ``argv[0]=`` lines to fd 1 when it connects."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(fd) for fd in fds]
    try:
        with open(os.devnull, "wb") as null:
            for fd in fds:
                os.dup2(null.fileno(), fd)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        ctypes.CDLL(None).fflush(None)  # C stdio may buffer: out with it while the fds go nowhere
        for fd, copy in zip(fds, saved):
            os.dup2(copy, fd)
            os.close(copy)


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("sim", "The simulated workspace: reset/step/demo_step/render/status over RPC, frames and state as streams.")
    with quiet_fds(1, 2):  # nothing but pybullet's banner is printed while it is imported
        from services.sim.node import SimNode
        from services.sim.service import SimService, frame_history
    add_dataclass_arguments(parser, SimConfig)
    add_dataclass_arguments(parser, SimServiceConfig, skip=("rig",))
    parser.add_argument("--task", default=None, help=f"start an episode of this task at once ({', '.join(TASKS)})")
    parser.add_argument("--seed", type=int, default=0, help="scene seed of that episode")

    def configs(a) -> tuple[SimConfig, SimServiceConfig]:
        if a.task is not None:
            get_task(a.task)
        return dataclass_from_args(SimConfig, a), dataclass_from_args(SimServiceConfig, a, rig=a.rig)

    args, (sim_config, service_config) = parse(parser, argv, configs)
    with quiet_fds(1):
        node = SimNode(sim_config)
    with ServiceRuntime.from_args("sim", args) as rt, node:
        pubs: dict = {}

        def publish(key: str, msg) -> None:
            if key not in pubs:
                # Reliable, and by default never blocking: a frozen subscriber must not hold up a step. Every
                # stream keeps a short history (zenoh.ext AdvancedPublisher): a frame dropped on a congested
                # link is recovered from it by the recorder's reliable subscription, or counted there as
                # missed. With block_streams (veg demo record) a put waits for the link and drops nothing.
                history = frame_history(msg, service_config.frame_history_mb) if isinstance(msg, RGBDFrame) else 32 if isinstance(msg, Episode) else 8
                pubs[key] = rt.bus.publisher(key, type(msg), reliable=True, block=service_config.block_streams, history=history)
                if service_config.wait_subscribers_s and not pubs[key].wait_matched(service_config.wait_subscribers_s):
                    rt.log.warning("no subscriber on %s after %g s: publishing anyway", key, service_config.wait_subscribers_s)
            # frames are numbered by the service, and the ground-truth node messages carry their frame's header
            pubs[key].publish(msg, keep_header=isinstance(msg, (RGBDFrame, ObjectDetections, HandKeypoints)))

        svc = SimService(node, service_config, publish)
        served = rt.serve(SIM, svc)  # state-changing procedures run at most once per request id
        actions = rt.bus.subscribe(keys.sim_action(rt.rig), Action, svc.on_action, mode="reliable")
        served.append(actions)
        if args.task is not None:
            svc.reset(ResetRequest(task=args.task, seed=args.seed))
            rt.log.info("episode of %s (seed %d) started: frames and state are out", args.task, args.seed)
        try:
            rt.wait(stats_every=30.0, stats=lambda: {"episodes": svc.episodes, "actions": actions.stats.as_dict(), "stale_actions": svc.stale_actions})
        finally:
            for s in served:  # finish the calls in flight before their publishers go (else: "Undeclared publisher")
                s.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
