"""``veg graph``: a robot rig's robot state and perception streams in, one GraphState per step out
(wiring of services/graph/node.py)."""

from __future__ import annotations

import sys

from common import keys
from common.config import add_dataclass_arguments, dataclass_from_args
from common.messages import GraphState, RobotState
from common.service import ServiceRuntime, parse, service_parser
from services.graph.config import GraphServiceConfig
from common.graph.demo import ImitationDemo
from services.graph.node import STREAM_TYPES, GraphService


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("graph", "Join veg/<rig>/sim/robot/state with the rig's perception streams; publish veg/<rig>/graph/state per step.")
    add_dataclass_arguments(parser, GraphServiceConfig)

    def build(a) -> tuple[GraphServiceConfig, ImitationDemo]:  # a bad flag or demonstration file: exit 2
        config = dataclass_from_args(GraphServiceConfig, a)
        demo = ImitationDemo.load(config.demo)
        GraphService(demo, config, a.rig, lambda m: None)  # the rig and the task's edges are checked here too
        return config, demo

    args, (config, demo) = parse(parser, argv, build)
    with ServiceRuntime.from_args("graph", args) as rt:
        pub = rt.bus.publisher(keys.graph_state(rt.rig), GraphState, reliable=True, block=False, history=8)
        svc = GraphService(demo, config, rt.rig, lambda m: pub.publish(m, keep_header=True), log=rt.log)
        rt.bus.subscribe(keys.sim_robot_state(rt.rig), RobotState, svc.on_robot, mode="reliable", history=False)
        for name, key in svc.keys.items():
            rt.bus.subscribe(key, STREAM_TYPES[name], svc.on_stream(name), mode="reliable", history=False)
        ticker = rt.every(0.02, svc.tick, "graph ticker")
        rt.log.info("graph of %s (%s perception, demo %s: %d steps, state dim %d), inputs %s", demo.task, config.perception,
                    config.demo, demo.T, demo.dim, ", ".join(svc.keys.values()))
        rt.wait(stats_every=30.0, stats=svc.stats)
        ticker.join(timeout=1.0)
    return 1 if rt.failed else 0


if __name__ == "__main__":
    sys.exit(main())
