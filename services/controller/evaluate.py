"""``veg eval POLICY.npz``: a saved policy run noise-free, as a run judges its kept policy, and the
simulator's success check on it.

The run the policy came from is read from the ``summary.json`` beside it (its task, seed,
demonstration file, perception and objects model, as that run used them), so the chain is the
same: per worker a simulator, the perception services and a graph service, each its own process.
``--seed`` evaluates the policy in another scene (a different start perturbation). Writes
``eval.json`` (or ``--out``) and prints one line.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from services.controller.config import ImitationSettings
from services.controller.run_config import RunConfig


def run_config_of(summary: dict[str, Any], base: Path) -> RunConfig:
    """The ``RunConfig`` a run's ``summary.json`` records (its ``run``), paths that no longer resolve
    from here looked up beside the summary (``base``); ValueError naming what is missing."""
    run = summary.get("run")
    if not isinstance(run, dict):
        raise ValueError("the summary has no 'run' (the run's settings): not a summary.json of veg imitate")
    if run.get("cost") != "graph":
        raise ValueError(f"the run used the {run.get('cost')!r} cost: only a graph-cost run's policy is evaluated")
    names = {f.name for f in dataclasses.fields(RunConfig)}
    kw = {k: v for k, v in run.items() if k in names}
    imitation = {f.name for f in dataclasses.fields(ImitationSettings)}
    kw["imitation"] = ImitationSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in run.get("imitation", {}).items() if k in imitation})
    kw["rigs"] = tuple(kw.get("rigs", ("robot-0",)))
    kw["record_demo"] = False  # the demonstration is the file the run parsed it into
    kw["demo_groundtruth"] = False
    for name in ("demo", "objects_model", "descriptors_model"):
        p = kw.get(name) or ""
        if p and not Path(p).exists() and (base / Path(p).name).exists():
            kw[name] = str(base / Path(p).name)
    if not kw.get("demo") or not Path(kw["demo"]).exists():
        raise ValueError(f"the run's demonstration file {kw.get('demo')!r} is not there (nor beside the summary in {base})")
    if kw.get("perception") == "learned" and not Path(kw.get("objects_model") or "").exists():
        raise ValueError(f"the run's objects model {kw.get('objects_model')!r} is not there: name it with --objects-model")
    return RunConfig(**kw)


def evaluate(rt, config: RunConfig, policy_path: Path, failed=lambda: None) -> dict[str, Any]:
    """The policy's noise-free mean on the first live worker, judged by the simulator's check."""
    from common.graph.cloning import final_object_error
    from common.graph.demo import ImitationDemo
    from services.controller.app import graph_envs
    from services.controller.faults import FaultLog
    from services.controller.imitation import action_override, execute_mean
    from services.controller.policy import LinearGaussianPolicy
    from services.controller.prepare import resolve_gripper
    from services.controller.rollout import StageTimes, WorkerPresence

    t0 = time.perf_counter()
    demo = ImitationDemo.load(config.demo)
    policy = LinearGaussianPolicy.load(policy_path)
    if policy.K.shape[2] != demo.dim:
        raise ValueError(f"{policy_path}: a policy on a {policy.K.shape[2]}-D state, the demonstration's layout is {demo.dim}-D: "
                         "not this run's policy")
    presence = WorkerPresence(config.rigs)
    watch = rt.bus.watch_alive(lambda tok, alive: tok.service == "sim" and presence.update(tok.rig, tok.instance, alive))
    try:
        times, faults = StageTimes(), FaultLog()
        envs = graph_envs(rt, config, demo, presence, times, failed)
        override = action_override(config.imitation, demo, resolve_gripper(config).override)
        env, X, U = execute_mean(envs, policy, override, config.imitation, 0, faults)
        per_step = demo.cost().eval(X, U).l
    finally:
        watch.undeclare()
    return {"policy": str(policy_path), "task": config.task, "seed": config.seed, "perception": config.perception,
            "success": bool(env.outcomes and env.outcomes[-1]), "failed": list(env.why[-1]) if env.why else [],
            "cost": float(np.sum(per_step)), "final_object_error_m": final_object_error(demo.layout, demo.plan, env.last_state),
            "worker": env.rig, "faults": faults.rows(), "wall_s": round(time.perf_counter() - t0, 1),
            "step_ms": times.summary()}


def eval_main(argv: list[str] | None = None) -> int:
    import os
    import sys

    from common.config import parse
    from common.service import ServiceRuntime, service_parser
    from services.controller.run_config import ALIVE_TIMEOUT_S, WorkersConfig, rigs_in_use, worker_specs

    parser = service_parser("eval", "Run a saved policy noise-free (as veg imitate judges its kept policy) and report the simulator's "
                            "success check. The run it came from is read from the summary.json beside it.")
    parser.add_argument("policy", help="a policy.npz of veg imitate")
    parser.add_argument("--summary", default="", help="the run's summary.json (default: beside the policy)")
    parser.add_argument("--seed", type=int, default=None, help="evaluate in this scene instead of the run's")
    parser.add_argument("--objects-model", default="", help="the objects model, where the run's is not there any more")
    parser.add_argument("--sim-args", default="", help="extra flags for the simulator, e.g. \"--substeps 48\"")
    parser.add_argument("--out", default="", help="where to write the result (default: eval.json beside the policy)")

    def build(a) -> tuple[RunConfig, Path]:
        policy = Path(a.policy)
        if not policy.is_file():
            raise ValueError(f"{policy}: no such policy file")
        summary_path = Path(a.summary) if a.summary else policy.parent / "summary.json"
        if not summary_path.is_file():
            raise ValueError(f"{summary_path}: no summary.json of the run (name it with --summary)")
        try:
            summary = json.loads(summary_path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{summary_path}: not JSON ({e})") from None
        if a.objects_model:
            summary.setdefault("run", {})["objects_model"] = a.objects_model
        config = run_config_of(summary, summary_path.parent)
        config = dataclasses.replace(config, rigs=("robot-0",), seed=config.seed if a.seed is None else a.seed)
        return config, Path(a.out) if a.out else policy.parent / "eval.json"

    args, (config, out) = parse(parser, argv, build)
    from common.launcher import build_children, launched

    with ServiceRuntime.from_args("controller", args) as rt:
        rt.bus.wait_peers(3.0, settle=1.0)
        busy = rigs_in_use(rt.bus.alive(timeout=ALIVE_TIMEOUT_S), config.rigs)
        if busy:
            print(f"veg eval: {busy}", file=sys.stderr)
            return 2
        specs, extra = worker_specs(config, WorkersConfig(workers=1, sim_args=args.sim_args))
        children = build_children(specs, extra, args.bus_config)
        for c in children:
            c.env = {**c.env, "VEG_LOG": os.environ.get("VEG_LOG", "WARNING")}
        rt.ready()
        with launched(children, max_restarts=1, restart_delay_s=0.5, stop_all_on_failure=False, out=sys.stderr) as launcher:
            result = evaluate(rt, config, Path(args.policy), launcher.failure)
    out.write_text(json.dumps(result, indent=2))
    verdict = "succeeded" if result["success"] else "FAILED its success check (" + "; ".join(result["failed"]) + ")"
    print(f"veg eval: {config.task} seed {config.seed}: the policy {verdict}; cost {result['cost']:.3f}, "
          f"final objects vs demonstration {100 * result['final_object_error_m']:.1f} cm, {result['wall_s']:.0f} s; wrote {out}")
    return 0
