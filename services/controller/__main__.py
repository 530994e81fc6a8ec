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
from common.bus import Bus, BusError
from common.config import add_dataclass_arguments, dataclass_from_args, to_metadata
from common.messages import Header, IterationReport, ResetRequest, RobotState, StepRequest
from common.service import ServiceRuntime, parse_service_args, service_parser
from services.controller.config import RunConfig
from services.controller.cost import StandInEndEffectorCost
from services.controller.plot import plot_cost_curve, plot_paths
from services.controller.rollout import EE, SimEnv, gripper_schedule, stand_in_reference
from services.recorder.config import RecorderConfig
from services.recorder.node import RecorderNode


class BusSimClient:
    """One simulator worker's RPCs."""

    def __init__(self, bus: Bus, rig: str, timeout: float):
        self.bus, self.rig, self.timeout = bus, rig, timeout
        self._reset, self._step = keys.rpc(rig, "sim", "reset"), keys.rpc(rig, "sim", "step")

    def reset(self, task: str, seed: int, variation: dict) -> RobotState:
        return self.bus.call(self._reset, ResetRequest(task=task, seed=seed, variation=variation), RobotState, timeout=self.timeout)

    def step(self, u: np.ndarray) -> RobotState:
        return self.bus.call(self._step, StepRequest(u=u), RobotState, timeout=self.timeout)


def wait_for_workers(bus: Bus, rigs: tuple[str, ...], timeout: float, stop: threading.Event, failed: Callable[[], str | None] = lambda: None) -> None:
    deadline = time.monotonic() + timeout
    while not stop.is_set():
        if failed():
            raise RuntimeError(f"a simulator worker failed: {failed()}")
        live = {(t.rig, t.service) for t in bus.alive(timeout=0.5)}
        missing = [r for r in rigs if (r, "sim") not in live]
        if not missing:
            return
        if time.monotonic() > deadline:
            raise RuntimeError(f"no simulator on rig(s) {', '.join(missing)} after {timeout:g} s (start them with `veg sim --rig RIG`)")
        time.sleep(0.2)


def run(rt: ServiceRuntime, config: RunConfig, *, progress: bool = True, failed: Callable[[], str | None] = lambda: None) -> dict:
    """One imitation run; returns the summary it also writes to ``<out>/summary.json``."""
    from services.controller.node import imitate  # lazily (scipy, ~0.7 s): a bad flag is rejected without it

    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ccfg = config.controller_config()
    override = gripper_schedule(config.gripper_schedule, config.task)
    wait_for_workers(rt.bus, config.rigs, 120.0, rt.stop, failed)
    envs = [SimEnv(BusSimClient(rt.bus, rig, config.step_timeout_s), config.task, config.seed, config.variation) for rig in config.rigs]
    x0 = envs[0].reset(config.seed)
    reference = stand_in_reference(x0, ccfg.episode_length, config.standin_offset)
    cost = StandInEndEffectorCost(EE, reference)
    rt.log.info("task %s: %s, %d iterations x %d rollouts on %d worker(s), cost: STAND-IN (end effector along %s m; tests the loop only)",
                config.task, ccfg.algorithm, ccfg.iterations, ccfg.rollouts, len(envs), list(config.standin_offset))
    report = rt.bus.publisher(keys.stream(rt.rig, "controller", "iteration"), IterationReport, reliable=True)
    recorder: dict = {}

    def on_iteration(i: int, _samples, info) -> None:
        report.publish(IterationReport(header=Header.now("controller"), task=config.task, algorithm=ccfg.algorithm, cost_name=config.cost,
                                       iteration=i, mean_cost=info.mean_cost, step_mult=info.step_mult))
        if rt.stop.is_set():
            raise KeyboardInterrupt
        if i == ccfg.iterations - 1 and config.record_final:  # the final rollouts come next
            node = RecorderNode(RecorderConfig(out=str(out / "final_rollouts.mcap"), rigs=config.rigs),
                                {"veg.imitate": to_metadata(config)})
            recorder["node"] = node
            recorder["subs"] = [rt.bus.subscribe(p, None, node.on_sample, mode="reliable", capacity=4096) for p in node.patterns()]
            time.sleep(0.5)  # let the subscriptions reach the workers

    t0 = time.monotonic()
    result = imitate(ccfg, envs, cost, progress=progress, action_override=override, callback=on_iteration)
    seconds = time.monotonic() - t0
    if recorder:
        for sub in recorder["subs"]:
            sub.drain(10.0)
            sub.close()
        recorder["node"].close()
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
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parse_service_args(parser, argv)
    try:
        if workers:
            if not 1 <= args.workers <= 8:
                raise ValueError(f"--workers {args.workers}: 1 to 8")
            config = dataclass_from_args(RunConfig, args, rigs=tuple(f"robot-{i}" for i in range(args.workers)))
        else:
            config = dataclass_from_args(RunConfig, args)
        gripper_schedule(config.gripper_schedule, config.task)
    except ValueError as e:
        parser.error(str(e))
    return parser, args, config


def _rollout_sheet(recording: Path, rig: str, png: Path) -> Path | None:
    """A contact sheet (first, middle, last frame) of the first final rollout of ``rig``."""
    from common import record
    from common.messages import RGBDFrame, decode
    from services.sim.preview import contact_sheet

    key = keys.camera_rgbd(rig, "front")
    frames, episodes = [], 0
    for rec in record.read(recording):
        if rec.key == keys.sim_episode(rig):
            episodes += 1
            if episodes > 2:  # reset, end: the first rollout is complete
                break
        elif rec.key == key and episodes >= 1:
            frames.append(decode(rec.payload, RGBDFrame, key=rec.key).color.data)
    return contact_sheet(frames, png) if frames else None


def _run_and_report(rt: ServiceRuntime, config: RunConfig, progress: bool, failed: Callable[[], str | None] = lambda: None) -> int:
    try:
        summary = run(rt, config, progress=progress, failed=failed)
    except KeyboardInterrupt:
        rt.log.info("interrupted")
        return 130
    except (RuntimeError, BusError) as e:
        rt.log.error("%s", e)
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
    launcher = Launcher(children, max_restarts=0, out=sys.stderr)
    workers = threading.Thread(target=launcher.run, name="workers", daemon=True)
    with ServiceRuntime.from_args("controller", args) as rt:
        rt.ready()
        workers.start()
        try:
            return _run_and_report(rt, config, not args.no_progress, lambda: launcher.failed)
        finally:
            launcher.stop.set()
            workers.join(timeout=30)


if __name__ == "__main__":
    sys.exit(main())
