"""``veg sim``: the simulated workspace as a Zenoh service (wiring of services/sim/service.py)."""

from __future__ import annotations

import sys

from common import keys
from common.config import add_dataclass_arguments, dataclass_from_args
from common.messages import Action, Empty, Episode, RenderRequest, ResetRequest, RGBDFrame, StepRequest
from common.service import ServiceRuntime, parse_service_args, service_parser
from services.sim.config import SimConfig
from services.sim.node import SimNode
from services.sim.service import SimService, SimServiceConfig


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("sim", "The simulated workspace: reset/step/demo_step/render/status over RPC, frames and state as streams.")
    add_dataclass_arguments(parser, SimConfig)
    add_dataclass_arguments(parser, SimServiceConfig, skip=("rig",))
    args = parse_service_args(parser, argv)
    try:
        sim_config = dataclass_from_args(SimConfig, args)
        service_config = dataclass_from_args(SimServiceConfig, args, rig=args.rig)
    except ValueError as e:
        parser.error(str(e))
    with ServiceRuntime.from_args("sim", args) as rt, SimNode(sim_config) as node:
        pubs: dict = {}

        def publish(key: str, msg) -> None:
            if key not in pubs:
                # Reliable, but never blocking: a frozen subscriber must not hold up a step. Low-rate
                # streams (episode events, states, ground truth) keep a history for late joiners.
                history = 0 if isinstance(msg, RGBDFrame) else 32 if isinstance(msg, Episode) else 8
                pubs[key] = rt.bus.publisher(key, type(msg), reliable=True, block=False, history=history)
            pubs[key].publish(msg)

        svc = SimService(node, service_config, publish)
        rig = service_config.rig
        # State-changing procedures run at most once per request id (a repeat gets the first reply).
        rt.bus.serve(keys.rpc(rig, "sim", "reset"), ResetRequest, svc.reset, once=True)
        rt.bus.serve(keys.rpc(rig, "sim", "step"), StepRequest, svc.step, once=True)
        rt.bus.serve(keys.rpc(rig, "sim", "demo_step"), Empty, svc.demo_step, once=True)
        rt.bus.serve(keys.rpc(rig, "sim", "render"), RenderRequest, svc.render)
        rt.bus.serve(keys.rpc(rig, "sim", "status"), Empty, svc.status)
        actions = rt.bus.subscribe(keys.sim_action(rig), Action, svc.on_action, mode="reliable")
        rt.wait(stats_every=30.0, stats=lambda: {"episodes": svc.episodes, "actions": actions.stats.as_dict()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
