"""The one list of services and ``veg`` commands: the CLI's dispatch table and ``veg up``'s
processes are both read from here, so a new service is added in one place.

A :class:`Service` runs as ``python -m <module>`` under ``veg up`` (``module`` None: planned,
not built yet) and owns zero or more ``veg`` commands. Tools that are no service (``veg info``,
``veg up`` itself) are in :data:`TOOLS`.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Command:
    target: str  # "module:function", called with the remaining argv
    help: str


@dataclass(frozen=True)
class Service:
    name: str
    module: str | None  # run by `veg up` as `python -m module`; None while planned
    commands: dict[str, Command] = field(default_factory=dict)
    help: str = ""
    replicas: bool = False  # may be named more than once by `veg up` (replicas sharing one stream)


SERVICES: tuple[Service, ...] = (
    Service("sim", "services.sim", {
        "sim": Command("services.sim.__main__:main", "the simulated workspace service"),
    }),
    Service("camera", "services.camera", {
        "camera": Command("services.camera.__main__:main", "publish RGB-D frames from the simulator, a recording or a folder"),
    }),
    Service("recorder", "services.recorder", {
        "record": Command("services.recorder.__main__:record_main", "record veg/<rig>/** to MCAP"),
        "replay": Command("services.recorder.__main__:replay_main", "republish a recording on its keys"),
    }),
    Service("controller", "services.controller", {
        "controller": Command("services.controller.__main__:main", "the PILQR controller"),
        "imitate": Command("services.controller.__main__:imitate_main", "learn a task by PILQR over the bus"),
        "eval": Command("services.controller.evaluate:eval_main", "run a saved policy.npz noise-free and report the simulator's success check"),
    }),
    Service("objects", "services.objects", {
        "objects": Command("services.objects.__main__:main", "detect the trained objects in camera frames (veg train objects makes the model); veg objects locate: where a model sees a robot scene's objects at reset"),
    }, replicas=True),
    Service("hands", "services.hands", {
        "hands": Command("services.hands.__main__:main", "hand keypoints, aperture and grasp state from RGB-D frames"),
    }),
    Service("descriptors", "services.descriptors", {
        "descriptors": Command("services.descriptors.__main__:main", "dense descriptor images of camera frames (veg train descriptors makes the model)"),
        "collect": Command("services.descriptors.collect:main", "collect training data (veg collect views: wrist-camera views of the workspace)"),
    }),
    Service("tcn", "services.tcn", {
        "tcn": Command("services.tcn.__main__:main", "the TCN baseline: a time-contrastive embedding of each camera frame (veg train tcn makes the model)"),
    }),
    Service("graph", "services.graph", {
        "graph": Command("services.graph.__main__:main", "the visual entity graph: a robot rig's state and perception per step -> GraphState"),
    }, help="the visual entity graph"),
)

TOOLS: dict[str, Command] = {
    "up": Command("common.launcher:main", "start services as separate processes (Ctrl-C stops all)"),
    "certs": Command("common.certs:main", "veg certs make DIR: a CA and one certificate per role, for --certs (mutual TLS, access control)"),
    "router": Command("common.router:main", "a Zenoh router for several hosts (services join it with --mode client --connect)"),
    "logs": Command("common.logs:logs_main", "a service's log from veg up --log-dir DIR (last lines, --follow)"),
    "info": Command("common.cli:info_main", "channels, schemas, counts, rates, gaps and duration of a recording (and its series)"),
    "export": Command("common.views.export:main", "veg export foxglove IN.mcap OUT.mcap: a recording with its Foxglove views; veg export layout OUT.json; veg export still IN.mcap OUT.png"),
    "view": Command("common.views.live:view_main", "serve the Foxglove views over a WebSocket (Foxglove/Lichtblick: Open connection, ws://localhost:8765), live or from --file"),
    "rerun": Command("common.rerun:main", "a recording's frames through live perception services again, outputs beside the originals (--check compares)"),
    "experiment": Command("tools.experiment:main", "veg experiment table1|fig3: the paper's Table 1 (every task variant x method, resumes) and Figure 3 (VEG against TCN) in simulation"),
    "recover": Command("common.cli:recover_main", "rewrite a recording cut off mid-write as a complete MCAP file"),
    "echo": Command("common.cli:echo_main", "print the messages on a key"),
    "hz": Command("common.cli:hz_main", "measure the rate of messages on a key"),
    "list": Command("common.cli:list_main", "live services (from liveliness tokens)"),
    "keys": Command("common.cli_bus:keys_main", "the keys carrying messages on the bus, with schema, rate and MB/s"),
    "pub": Command("common.cli_bus:pub_main", "publish a message built from JSON (veg pub KEY SCHEMA '{...}')"),
    "call": Command("common.cli_bus:call_main", "call a service's procedure by hand (veg call sim.reset '{\"task\": \"push-straight\"}')"),
    "train": Command("common.training:cli_main", "train a service's network (veg train objects|hands|descriptors ...)"),
    "demo": Command("services.demo.record:main", "record a demonstration by the simulated hand, parse one into its graph (veg demo record|parse ...)"),
    "cost-curves": Command("tools.pictures:cost_curves_main", "PNG: per-step graph cost of robot executions against a demonstration (Figure 3)"),
    "overlay": Command("tools.pictures:overlay_main", "PNG contact sheet: graph nodes and attended edges on demonstration and robot frames"),
}

BUILT: dict[str, str] = {s.name: s.module for s in SERVICES if s.module}  # service -> module
PLANNED: tuple[str, ...] = tuple(s.name for s in SERVICES if not s.module)
REPLICATED: tuple[str, ...] = tuple(s.name for s in SERVICES if s.replicas)


def commands() -> dict[str, Command]:
    """Every ``veg`` command: the tools, then each service's."""
    out = dict(TOOLS)
    for s in SERVICES:
        for name, c in s.commands.items():
            if name in out:
                raise ValueError(f"veg command {name!r} named twice")
            out[name] = c
    return out
