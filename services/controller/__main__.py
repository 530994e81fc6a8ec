"""``veg controller`` and ``veg imitate``: PILQR over the bus (wiring of services/controller).

``veg controller --task T --rigs robot-0,robot-1`` learns against simulator workers that are
already running. ``veg imitate --task T --workers 2`` starts the workers itself, as separate
processes, then does the same, and stops them at the end.

Outputs in ``--out``: ``policy.npz``, ``costs.json``, ``cost.png``, ``summary.json`` and
``final_rollouts.mcap`` (everything the workers published during the final rollouts), and
two pictures: ``paths.png`` (the final rollouts' end-effector paths, top view) and
``final_rollout.png`` (first, middle and last frame of one final rollout).
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from common import keys
from common.bus import BusError
from common.config import add_dataclass_arguments, dataclass_from_args, to_metadata
from common.messages import Header, IterationReport
from common.service import ServiceRuntime, parse_service_args, service_parser, watch_alive
from services.controller.config import RunConfig
from services.controller.cost import StandInEndEffectorCost
from services.controller.node import EnvLost, imitate
from services.controller.plot import plot_cost_curve, plot_paths
from services.controller.rollout import EE, BadState, SimEnv, SimWorker, WorkerPresence, gripper_schedule, stand_in_reference
from services.recorder.config import RecorderConfig
from services.recorder.node import RecorderNode


def wait_for_workers(presence: WorkerPresence, rigs: tuple[str, ...], timeout: float, stop: threading.Event, failed: Callable[[], str | None] = lambda: None) -> None:
    """Until every rig's simulator holds its liveliness token (as the run's watch sees them)."""
    deadline = time.monotonic() + timeout
    while not stop.is_set():
        if failed():
            raise RuntimeError(f"a simulator worker failed: {failed()}")
        missing = [r for r in rigs if not presence.up(r)]
        if not missing:
            return
        if time.monotonic() > deadline:
            raise RuntimeError(f"no simulator on rig(s) {', '.join(missing)} after {timeout:g} s (start them with `veg sim --rig RIG`)")
        time.sleep(0.1)
    raise KeyboardInterrupt


def run(rt: ServiceRuntime, config: RunConfig, *, progress: bool = True, failed: Callable[[], str | None] = lambda: None) -> dict:
    """One imitation run; returns the summary it also writes to ``<out>/summary.json``. A run that
    ends early (an error, Ctrl-C) still writes ``summary.json`` with the reason and what it has."""
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    presence = WorkerPresence(config.rigs)
    watch = watch_alive(rt.bus, lambda tok, alive: tok.service == "sim" and presence.update(tok.rig, tok.instance, alive))
    costs: list[float] = []
    try:
        return _learn(rt, config, out, presence, costs, progress, failed)
    except BaseException as e:
        reason = "interrupted" if isinstance(e, KeyboardInterrupt) else f"{type(e).__name__}: {e}"
        (out / "summary.json").write_text(json.dumps({
            "task": config.task, "status": "stopped", "reason": reason, "iterations_done": len(costs), "costs": costs,
            "worker_events": presence.event_dicts(), "files": sorted({p.name for p in out.iterdir()} | {"summary.json"})}, indent=2))
        raise
    finally:
        watch.undeclare()


def _learn(rt: ServiceRuntime, config: RunConfig, out: Path, presence: WorkerPresence, costs: list[float], progress: bool,
           failed: Callable[[], str | None]) -> dict:
    ccfg = config.controller_config()
    override = gripper_schedule(config.gripper_schedule, config.task)
    wait_for_workers(presence, config.rigs, 120.0, rt.stop, failed)
    envs = [SimEnv(SimWorker(rt.bus.call, rig, config.step_timeout_s, presence, stop=rt.stop), config.task, config.seed, config.variation) for rig in config.rigs]
    x0 = envs[0].reset(config.seed)
    reference = stand_in_reference(x0, ccfg.episode_length, config.standin_offset)
    cost = StandInEndEffectorCost(EE, reference)
    rt.log.info("task %s: %s, %d iterations x %d rollouts on %d worker(s), cost: STAND-IN (end effector along %s m; tests the loop only)",
                config.task, ccfg.algorithm, ccfg.iterations, ccfg.rollouts, len(envs), list(config.standin_offset))
    report = rt.bus.publisher(keys.stream(rt.rig, "controller", "iteration"), IterationReport, reliable=True, block=False, history=64)
    recorder: dict = {}

    def on_iteration(i: int, _samples, info) -> None:
        costs.append(float(info.mean_cost))
        report.publish(IterationReport(header=Header.now("controller"), task=config.task, algorithm=ccfg.algorithm, cost_name=config.cost,
                                       iteration=i, mean_cost=info.mean_cost, step_mult=info.step_mult))
        if rt.stop.is_set():
            raise KeyboardInterrupt
        if i == ccfg.iterations - 1 and config.record_final:  # the final rollouts come next
            node = RecorderNode(RecorderConfig(out=str(out / "final_rollouts.mcap"), rigs=config.rigs, overwrite=True),
                                {"veg.imitate": to_metadata(config)})
            recorder["node"] = node
            recorder["subs"] = [rt.bus.subscribe(p, None, node.on_sample, mode="reliable", capacity=4096, history=False)  # from now on only
                                for p in node.patterns()]
            time.sleep(0.5)  # let the subscriptions reach the workers

    t0 = time.monotonic()
    try:
        result = imitate(ccfg, envs, cost, progress=progress, action_override=override, callback=on_iteration)
    finally:  # also when the run ends early: the final rollouts' file is closed, with its summary
        for sub in recorder.get("subs", []):
            sub.drain(10.0)
            sub.close()
        if recorder:
            recorder["node"].close()
    seconds = time.monotonic() - t0
    result.policy.save(out / "policy.npz")
    (out / "costs.json").write_text(json.dumps({"cost": config.cost, "algorithm": ccfg.algorithm, "costs": result.costs.tolist()}))
    plot_cost_curve({f"{ccfg.algorithm} ({config.cost} cost)": result.costs}, out / "cost.png", title=f"{config.task}: stand-in cost per iteration")
    plot_paths(result.X[:, :, list(EE)], reference, out / "paths.png", title=f"{config.task}: final rollouts vs the stand-in reference (top view)")
    if recorder:
        sheet = _rollout_sheet(out / "final_rollouts.mcap", config.rigs[0], out / "final_rollout.png")
        if sheet is None:
            rt.log.warning("no camera frames in the final rollouts: no final_rollout.png")
    final_ee = result.X[:, -1, list(EE)]
    summary = {
        "task": config.task, "algorithm": ccfg.algorithm, "cost": config.cost, "iterations": ccfg.iterations, "rollouts": ccfg.rollouts,
        "workers": len(envs), "seconds": round(seconds, 1), "initial_cost": float(result.costs[0]), "final_cost": float(result.costs[-1]),
        "final_ee_error_m": float(np.linalg.norm(final_ee - reference[-1], axis=1).mean()),
        "status": "done", "worker_events": presence.event_dicts(),
        "files": sorted({p.name for p in out.iterdir()} | {"summary.json"}),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    rt.log.info("cost %.4g -> %.4g in %.0f s; wrote %s", summary["initial_cost"], summary["final_cost"], seconds, out)
    return summary


def _parse(name: str, description: str, argv: list[str] | None, *, workers: bool):
    parser = service_parser(name, description)
    add_dataclass_arguments(parser, RunConfig, skip=("rigs",) if workers else ())
    if workers:
        parser.add_argument("--workers", type=int, default=2, help="simulator processes to start (rigs robot-0 ...)")
        parser.add_argument("--sim-args", default="", help="extra flags for each simulator, e.g. \"--substeps 48\"")
        parser.add_argument("--worker-restarts", type=int, default=3, help="crashes of one worker (within 60 s) that are restarted; the run goes on without a worker past them")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parse_service_args(parser, argv)
    try:
        if workers:
            if not 1 <= args.workers <= 8:
                raise ValueError(f"--workers {args.workers}: 1 to 8")
            if args.worker_restarts < 0:
                raise ValueError(f"--worker-restarts {args.worker_restarts}: 0 or more")
            config = dataclass_from_args(RunConfig, args, rigs=tuple(f"robot-{i}" for i in range(args.workers)))
        else:
            config = dataclass_from_args(RunConfig, args)
        gripper_schedule(config.gripper_schedule, config.task)
    except ValueError as e:
        parser.error(str(e))
    return parser, args, config


def _rollout_sheet(recording: Path, rig: str, png: Path) -> Path | None:
    """A contact sheet (first, middle, last frame) of the first final rollout of ``rig``."""
    from services.sim.preview import contact_sheet, first_episode_frames

    frames = first_episode_frames(recording, keys.camera_rgbd(rig, "front"), keys.sim_episode(rig))
    return contact_sheet(frames, png) if frames else None


def _run_and_report(rt: ServiceRuntime, config: RunConfig, progress: bool, failed: Callable[[], str | None] = lambda: None) -> int:
    try:
        summary = run(rt, config, progress=progress, failed=failed)
    except KeyboardInterrupt:
        rt.log.info("interrupted")
        return 130
    except (RuntimeError, BusError, BadState, EnvLost) as e:
        rt.log.error("%s (summary.json has the reason)", e)
        return 1
    print(json.dumps(summary))
    return 0


def main(argv: list[str] | None = None) -> int:
    _, args, config = _parse("controller", "Learn a task by PILQR against running simulator workers.", argv, workers=False)
    with ServiceRuntime.from_args("controller", args) as rt:
        rt.ready()
        return _run_and_report(rt, config, not args.no_progress)


def imitate_main(argv: list[str] | None = None) -> int:
    import shlex

    from common.launcher import Launcher, build_children

    _, args, config = _parse("imitate", "Start simulator workers and learn a task by PILQR over the bus.", argv, workers=True)
    extra = shlex.split(args.sim_args)
    children = build_children([f"sim@{rig}" for rig in config.rigs], {f"sim@{rig}": extra for rig in config.rigs}, args.bus_config)
    for c in children:
        c.env = {**c.env, "VEG_LOG": os.environ.get("VEG_LOG", "WARNING")}
    launcher = Launcher(children, max_restarts=args.worker_restarts, restart_delay_s=0.5, stop_all_on_failure=False, out=sys.stderr)
    workers = threading.Thread(target=launcher.run, name="workers", daemon=True)
    with ServiceRuntime.from_args("controller", args) as rt:
        rt.ready()
        workers.start()
        try:
            return _run_and_report(rt, config, not args.no_progress, lambda: "; ".join(launcher.gave_up.values()) or None)
        finally:
            launcher.stop.set()
            workers.join(timeout=30)


if __name__ == "__main__":
    sys.exit(main())
