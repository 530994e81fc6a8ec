"""``veg tcn``: the TCN baseline's embedding of each camera frame (wiring of services/tcn/node.py)."""

from __future__ import annotations

import sys

from common import keys
from common.config import add_dataclass_arguments, dataclass_from_args
from common.service import ServiceRuntime, parse, service_parser
from common.training import set_threads
from services.tcn.config import TcnConfig
from services.tcn.node import TcnNode, TcnService


def targets_main(argv: list[str]) -> int:
    """``veg tcn targets --model M --demo R.mcap --steps T --out W.npz``: the demonstration's embedding per episode step."""
    import argparse
    import json

    import numpy as np

    from common.tasks import get_task  # noqa: F401 - the step length is the tasks'

    ap = argparse.ArgumentParser(prog="veg tcn targets", description="the TCN embedding of a demonstration recording per episode step "
                                 "(the frame nearest each step's time): the TCN cost's targets")
    ap.add_argument("--model", required=True, help="the TCN model file (veg train tcn)")
    ap.add_argument("--demo", required=True, help="the demonstration recording (veg demo record)")
    ap.add_argument("--steps", type=int, required=True, help="episode steps (the demonstration plan's)")
    ap.add_argument("--step-s", type=float, default=0.4, help="seconds per step")
    ap.add_argument("--camera", default="front")
    ap.add_argument("--out", required=True, help="the .npz to write (w: steps x D)")
    a = ap.parse_args(argv)
    from services.tcn.net import TcnModel
    from services.tcn.node import demo_embeddings

    try:
        if a.steps < 1:
            raise ValueError(f"--steps {a.steps}: at least 1")
        model = TcnModel.load(a.model)
        w = demo_embeddings(model, a.demo, a.steps, a.step_s, a.camera)
    except ValueError as e:
        ap.error(str(e))
    np.savez(a.out, w=w, model=model.sha, demo=str(a.demo))
    print(json.dumps({"out": a.out, "steps": int(w.shape[0]), "dim": int(w.shape[1]), "model": model.sha[:12]}))
    return 0


def main(argv: list[str] | None = None) -> int:
    verb = sys.argv[1:] if argv is None else argv
    if verb[:1] == ["targets"]:  # veg tcn targets ...: a command, not the service
        return targets_main(list(verb[1:]))
    parser = service_parser("tcn", "Embed veg/<rig>/camera/<camera>/rgbd frames (TCN baseline), publish veg/<rig>/tcn/<camera>/embedding.")
    add_dataclass_arguments(parser, TcnConfig)

    def build(a) -> tuple[TcnConfig, TcnService]:  # a bad flag or model file: exit 2
        from services.tcn.net import TcnModel

        config = dataclass_from_args(TcnConfig, a)
        set_threads(config.threads)
        return config, TcnService(TcnNode(TcnModel.load(config.model), config.camera))

    args, (config, svc) = parse(parser, argv, build)
    with ServiceRuntime.from_args("tcn", args) as rt:
        rt.log.info("TCN embedding (%s) from %s on %s", svc.node.model.describe(), config.model, keys.camera_rgbd(rt.rig, config.camera))
        rt.perceive(svc, keys.camera_rgbd(rt.rig, config.camera), keys.tcn_embedding(rt.rig, config.camera))
    return 0


if __name__ == "__main__":
    sys.exit(main())
