"""``veg sim``: the simulated workspace as a Zenoh service (wiring of services/sim/service.py)."""

from __future__ import annotations

import sys

from common import keys
from common.config import add_dataclass_arguments, dataclass_from_args
from common.messages import Action, Empty, RenderRequest, ResetRequest, StepRequest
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
                pubs[key] = rt.bus.publisher(key, type(msg), reliable=True)  # the sim is the source: it may wait, not drop
            pubs[key].publish(msg)

        svc = SimService(node, service_config, publish)
        rig = service_config.rig
        served = [rt.bus.serve(keys.rpc(rig, "sim", "reset"), ResetRequest, svc.reset),
                  rt.bus.serve(keys.rpc(rig, "sim", "step"), StepRequest, svc.step),
                  rt.bus.serve(keys.rpc(rig, "sim", "demo_step"), Empty, svc.demo_step),
                  rt.bus.serve(keys.rpc(rig, "sim", "render"), RenderRequest, svc.render),
                  rt.bus.serve(keys.rpc(rig, "sim", "status"), Empty, svc.status)]
        actions = rt.bus.subscribe(keys.sim_action(rig), Action, svc.on_action, mode="reliable")
        served.append(actions)
        try:
            rt.wait(stats_every=30.0, stats=lambda: {"episodes": svc.episodes, "actions": actions.stats.as_dict()})
        finally:
            for s in served:  # finish the calls in flight before their publishers go (else: "Undeclared publisher")
                s.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
