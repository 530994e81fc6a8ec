"""One imitation run over the bus (``veg controller``, ``veg imitate``), free of process wiring:
the ``__main__`` builds the configs and the runtime, this module learns and writes the outputs.

The graph cost (default; :func:`_learn_graph`): the state per step is the graph service's, the
cost ``GraphCost`` on the demonstration file both read, the loop ``imitation.learn`` (the one the
in-process harness runs too). The stand-in cost (:func:`_learn`) is for tests of the loop only.

Outputs in ``--out``: ``policy.npz``, ``costs.json``, ``cost.png``, ``cost_steps.png``, ``summary.json`` and
``final_rollouts.mcap`` (everything the workers published during the final rollouts), and two
pictures: ``paths.png`` (the final rollouts' end-effector paths, top view) and
``final_rollout.png`` (4 steps of one final rollout with the graph drawn on them, under the
demonstration's frames with theirs: ``services.controller.sheet``). A run that ends
early (an error, Ctrl-C) still writes ``summary.json`` with the reason and what it has.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from common import keys
from common.config import to_dict, to_metadata
from common.graph.demo import ImitationDemo
from common.errors import BusError, Stopped
from common.liveliness import ServicesAbsent
from common.messages import Empty, GraphState, Header, IterationReport
from common.procedures import SIM
from common.recording.sink import McapSink
from common.samples import RawSample
from common.service import ServiceRuntime
from services.controller.prepare import resolve_gripper
from services.controller.run_config import TCN_DIM, RunConfig
from services.controller.cost import StandInEndEffectorCost
from services.controller.imitation import LoopHooks, action_override, learn
from services.controller.faults import FaultLog
from services.controller.imitation import summary as imitation_summary
from services.controller.errors import BadState, EnvLost
from services.controller.node import imitate
from services.controller.outputs import write_outputs
from services.controller.plot import plot_cost_curve, plot_paths
from services.controller.sheet import rollout_sheet
from services.controller.rollout import EE, GraphEnv, GraphStates, InvalidStep, SimEnv, SimWorker, StageTimes, WorkerPresence, stand_in_reference

WORKERS_TIMEOUT_S = 120.0  # how long a run waits for its simulators to come up


class FinalRecording:
    """Records the workers' streams (``veg/<rig>/**``) during the final rollouts to an MCAP file.

    Subscribed at :meth:`arm` (at once unless ``arm_now`` is False), recording only between
    :meth:`start` and :meth:`close`. The graph run arms it one episode before the final rollouts
    (the judged mean execution runs in between, so the subscriptions have reached every worker: no
    sleep needed): subscribed all run long it takes every camera frame of every step to this process
    too, which cost the learned chain ~10 ms a step (98 vs 86 ms median, measured side by side)."""

    def __init__(self, rt: ServiceRuntime, path: Path, rigs: tuple[str, ...], metadata: dict[str, dict[str, str]], arm_now: bool = True):
        self.path, self._metadata, self._rt, self._rigs = path, metadata, rt, rigs
        self._sink: McapSink | None = None
        self._lock = threading.Lock()
        self._subs: list = []
        if arm_now:
            self.arm()

    def arm(self) -> None:
        if not self._subs:
            self._subs = [self._rt.bus.subscribe(keys.rig_streams(r), None, self._on_sample, mode="reliable", capacity=4096, history=False)
                          for r in self._rigs]

    def start(self) -> None:
        with self._lock:
            self._sink = McapSink(self.path, metadata=self._metadata, overwrite=True)

    def _on_sample(self, sample: RawSample) -> None:  # the subscription's own thread: may write
        with self._lock:
            if self._sink is not None:
                self._sink.write(sample.key, sample.payload, sample.encoding, sample.recv_ns)
                self._sink.write_views_of(sample.key, sample.payload, sample.encoding, sample.recv_ns)  # Foxglove views beside

    @property
    def started(self) -> bool:
        return self._sink is not None

    def close(self) -> None:
        for sub in self._subs:
            sub.drain(10.0)
            sub.close()
        with self._lock:
            if self._sink is not None:
                self._sink.close()


def run(rt: ServiceRuntime, config: RunConfig, *, progress: bool = True, failed: Callable[[], str | None] = lambda: None,
        stages: dict[str, float] | None = None) -> dict:
    """One imitation run; returns the summary it also writes to ``<out>/summary.json``. ``stages``:
    seconds spent before the run (``veg imitate``'s demonstration recording), counted in ``wall_s``."""
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    presence = WorkerPresence(config.rigs)
    faults = FaultLog()

    gone: set[tuple[str, str, str]] = set()

    def on_token(tok, alive: bool) -> None:
        if tok.service == "sim":
            presence.update(tok.rig, tok.instance, alive)
        if tok.rig not in config.rigs:
            return
        # every service of a worker's chain on record, the simulator's too: when it goes, and when one comes back after a loss
        who = (tok.rig, tok.service, tok.instance)
        if not alive:
            gone.add(who)
            faults.add("service_lost", tok.rig, f"{tok.service} instance {tok.instance}: its liveliness token went away", service=tok.service)
        elif any(g[:2] == who[:2] for g in gone):
            gone.difference_update({g for g in gone if g[:2] == who[:2]})
            faults.add("service_back", tok.rig, f"{tok.service} instance {tok.instance}", service=tok.service)

    watch = rt.bus.watch_alive(on_token)
    costs: list[float] = []
    t_start = time.perf_counter() - sum((stages or {}).values())
    try:
        if config.graph_chain:
            return _learn_graph(rt, config, out, presence, costs, progress, failed, stages or {}, faults)
        return _learn(rt, config, out, presence, costs, progress, failed)
    except BaseException as e:
        reason = "interrupted" if isinstance(e, (KeyboardInterrupt, Stopped)) else f"{type(e).__name__}: {e}"
        write_stopped_summary(config, reason, costs, presence.event_dicts(), stages or {}, t_start, faults.rows())
        if len(costs) > 1:  # the iterations that finished, as a finished run's cost.png
            plot_cost_curve({"noisy rollouts (mean)": np.array(costs)}, out / "cost.png",
                            title=f"{config.task} seed {config.seed}: {config.cost} cost, stopped after {len(costs)} iterations")
        raise
    finally:
        watch.undeclare()


def write_stopped_summary(config: RunConfig, reason: str, costs: list[float], worker_events: list, stages: dict[str, float],
                          t_start: float, faults: list[dict] | None = None) -> Path:
    """Write ``<out>/summary.json`` of a run that ended early (while it prepared its demonstration or learned)."""
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "summary.json"
    path.write_text(json.dumps(stopped_summary(config, out, reason, costs, worker_events, stages, t_start, faults), indent=2, default=float))
    return path


def stopped_summary(config: RunConfig, out: Path, reason: str, costs: list[float], worker_events: list, stages: dict[str, float],
                    t_start: float, faults: list[dict] | None = None) -> dict:
    """``summary.json`` of a run that ended early: every fact a finished run's has, those not known None."""
    demo_perception = None
    if config.graph_chain and config.demo.endswith(".npz") and Path(config.demo).is_file():
        try:
            demo_perception = ImitationDemo.load(config.demo).perception
        except (OSError, ValueError, KeyError):
            pass
    return {
        "task": config.task, "success": None, "seed": config.seed, "cost": config.cost,
        "perception": config.perception if config.graph_chain else None, "demo_perception": demo_perception,
        "status": "stopped", "reason": reason, "iterations": max(len(costs) - 1, 0), "iterations_done": len(costs),
        "first_success_iteration": None, "final_cost": costs[-1] if costs else None, "final_object_error_m": None,
        "wall_s": round(time.perf_counter() - t_start, 1), "stage_s": {k: round(v, 2) for k, v in stages.items()},
        "gripper_schedule_source": "--gripper-schedule" if config.gripper_schedule else None, "costs": costs,
        "demo": config.demo, "run": to_dict(config), "worker_events": worker_events, "faults": faults or [],
        "files": sorted({p.name for p in out.iterdir()} | {"summary.json"})}


def _learn(rt: ServiceRuntime, config: RunConfig, out: Path, presence: WorkerPresence, costs: list[float], progress: bool,
           failed: Callable[[], str | None]) -> dict:
    ccfg = config.controller_config()
    gripper = resolve_gripper(config)  # the stand-in cost has no demonstration: only --gripper-schedule fixes it
    override = gripper.override
    rt.bus.wait_alive([(r, "sim") for r in config.rigs], WORKERS_TIMEOUT_S, stop=rt.stop,
                      failed=lambda: failed() and f"a simulator worker failed: {failed()}",
                      what=" (start them with `veg sim --rig RIG`)")
    envs = [SimEnv(SimWorker(rt.bus.call, rig, config.step_timeout_s, presence, stop=rt.stop), config.task, config.seed, config.variation) for rig in config.rigs]
    x0 = envs[0].reset(config.seed)
    reference = stand_in_reference(x0, ccfg.episode_length, config.standin_offset)
    cost = StandInEndEffectorCost(EE, reference)
    rt.log.info("task %s: %s, %d iterations x %d rollouts on %d worker(s), cost: STAND-IN (end effector along %s m; tests the loop only)",
                config.task, ccfg.algorithm, ccfg.iterations, ccfg.rollouts, len(envs), list(config.standin_offset))
    report = rt.bus.publisher(keys.stream(rt.rig, "controller", "iteration"), IterationReport, reliable=True, block=False, history=64)
    final = FinalRecording(rt, out / "final_rollouts.mcap", config.rigs, {"veg.imitate": to_metadata(config)}) if config.record_final else None

    def on_iteration(i: int, _samples, info) -> None:
        costs.append(float(info.mean_cost))
        report.publish(IterationReport(header=Header.now("controller"), task=config.task, algorithm=ccfg.algorithm, cost_name=config.cost,
                                       iteration=i, mean_cost=info.mean_cost, step_mult=info.step_mult))
        if rt.stop.is_set():
            raise Stopped(f"stopped after iteration {i}")
        if i == ccfg.iterations - 1 and final is not None:  # the final rollouts come next
            final.start()

    t0 = time.monotonic()
    try:
        result = imitate(ccfg, envs, cost, progress=progress, action_override=override, callback=on_iteration)
    finally:  # also when the run ends early: the final rollouts' file is closed, with its summary
        if final is not None:
            final.close()
    seconds = time.monotonic() - t0
    result.policy.save(out / "policy.npz")
    (out / "costs.json").write_text(json.dumps({"cost": config.cost, "algorithm": ccfg.algorithm, "costs": result.costs.tolist()}))
    plot_cost_curve({f"{ccfg.algorithm} ({config.cost} cost)": result.costs}, out / "cost.png", title=f"{config.task}: stand-in cost per iteration")
    plot_paths(result.X[:, :, list(EE)], reference, out / "paths.png", title=f"{config.task}: final rollouts vs the stand-in reference (top view)")
    if final is not None and final.started and rollout_sheet(final.path, config.rigs[0], out / "final_rollout.png") is None:
        rt.log.warning("no camera frames in the final rollouts: no final_rollout.png")
    final_ee = result.X[:, -1, list(EE)]
    summary = {
        "task": config.task, "algorithm": ccfg.algorithm, "cost": config.cost, "iterations": ccfg.iterations, "rollouts": ccfg.rollouts,
        "workers": len(envs), "seconds": round(seconds, 1), "initial_cost": float(result.costs[0]), "final_cost": float(result.costs[-1]),
        "final_ee_error_m": float(np.linalg.norm(final_ee - reference[-1], axis=1).mean()),
        "gripper_schedule": gripper.text or None, "gripper_schedule_source": gripper.source,
        "status": "done", "worker_events": presence.event_dicts(),
        "files": sorted({p.name for p in out.iterdir()} | {"summary.json"}),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    rt.log.info("cost %.4g -> %.4g in %.0f s; wrote %s", summary["initial_cost"], summary["final_cost"], seconds, out)
    return summary


def _learn_graph(rt: ServiceRuntime, config: RunConfig, out: Path, presence: WorkerPresence, costs: list[float], progress: bool,
                 failed: Callable[[], str | None], stages: dict[str, float], faults: FaultLog | None = None) -> dict:
    """The imitation loop (``imitation.learn``) over the bus: the state per step is the graph service's."""
    t_start = time.perf_counter() - sum(stages.values())
    times = StageTimes()
    for k, v in stages.items():
        times.add(k, v)
    demo = ImitationDemo.load(config.demo)
    if demo.task != config.task:
        raise ValueError(f"demonstration graph {config.demo} is of task {demo.task}, the run's is {config.task}")
    settings = config.imitation
    tcn = config.cost == "tcn"
    if tcn:  # the TCN baseline: nothing of VEG's parse (tcn.py)
        from services.controller.tcn import (ProjectedEnv, gripper_at_reset, keep_indices, load_targets, targets_path, tcn_cost,
                                             tcn_gripper, tcn_settings)

        settings = tcn_settings(settings)
        w = load_targets(targets_path(config), demo.T)
    ccfg = settings.controller_config(config.task, config.seed, workers=len(config.rigs))
    if tcn:
        ccfg = tcn_gripper(ccfg, config.task)
    gripper = resolve_gripper(config)  # stack tasks: the demonstration's open/close sequence, unless --gripper-schedule
    if gripper.moved:
        rt.log.info("gripper schedule %s (read from the demonstration: %s): %s", gripper.text, gripper.as_read,
                    "; ".join(f"the change at step {a} waits until the gripper is there, step {b}" for a, b in gripper.moved))
    override = None if tcn and not config.gripper_schedule else action_override(settings, demo, gripper.override)
    t0 = time.perf_counter()
    envs = graph_envs(rt, config, demo, presence, times, failed)
    if tcn:
        envs = [ProjectedEnv(e, keep_indices(demo.dim)) for e in envs]
    cost = tcn_cost(w) if tcn else demo.cost()
    times.add("start", time.perf_counter() - t0)
    rt.log.info("task %s: %s, %d iterations x %d rollouts on %d worker(s), cost: %s (demonstration %s, perception %s%s), state dim %d",
                config.task, ccfg.algorithm, ccfg.iterations, ccfg.rollouts, len(envs), "TCN (the baseline)" if tcn else "GRAPH",
                config.demo, config.perception, ", a NAMED ORACLE" if config.perception == "groundtruth" else "",
                len(keep_indices(demo.dim)) if tcn else demo.dim)
    report = rt.bus.publisher(keys.stream(rt.rig, "controller", "iteration"), IterationReport, reliable=True, block=False, history=64)
    meta = {"veg.imitate": to_metadata(config), "veg.perception": {"perception": config.perception, "oracle": str(config.perception == "groundtruth").lower()}}
    final = FinalRecording(rt, out / "final_rollouts.mcap", config.rigs, meta, arm_now=False) if config.record_final else None

    class Hooks(LoopHooks):
        def iteration(self, i: int, rollout_cost: float, step_mult: float, row: dict) -> None:
            costs.append(rollout_cost)
            report.publish(IterationReport(header=Header.now("controller"), task=config.task, algorithm=ccfg.algorithm, cost_name=config.cost,
                                           iteration=i, mean_cost=rollout_cost, step_mult=step_mult))
            rt.log.info("iteration %d: rollouts' cost %.3f, mean execution cost %.3f, success %s, final objects vs demo %.1f cm",
                        i, rollout_cost, row["mean_execution_cost"], row["success"], 100 * row["final_object_error_m"])
            if rt.stop.is_set():
                raise Stopped(f"stopped after iteration {i}")

        def before_judging(self) -> None:
            if final is not None:
                final.arm()  # one episode before the final rollouts (see FinalRecording)

        def before_final(self) -> None:
            if final is not None:
                final.start()

        def after_final(self) -> None:
            if final is not None:
                final.close()

    start_from = (lambda x0: gripper_at_reset(config.task, x0)) if tcn and override is None else None
    result = learn(settings, ccfg, envs, cost, demo, override, Hooks(), times, progress, faults, start_from)
    if final is not None and final.started and rollout_sheet(final.path, config.rigs[0], out / "final_rollout.png", demo, config.camera) is None:
        rt.log.warning("no camera frames in the final rollouts: no final_rollout.png")
    summary = imitation_summary(result, settings, demo, seed=config.seed, perception=config.perception, times=times,
                                wall_s=time.perf_counter() - t_start, workers=len(envs), demo=config.demo,
                                gripper_schedule=gripper.text or None, gripper_schedule_source=gripper.source,
                                gripper_schedule_as_read=gripper.as_read or gripper.text or None,
                                run=to_dict(config), status="done", worker_events=presence.event_dicts(),
                                faults=faults.rows() if faults is not None else [], fault_counts=faults.counts() if faults is not None else {},
                                cost=config.cost)
    write_outputs(out, summary, result, f"{config.task} seed {config.seed}: {config.cost} cost, perception={config.perception}")
    ms = summary["step_ms"]
    rt.log.info("success %s (kept iteration %s, first success %s), final cost %.3f, %.0f s; per step (median ms): %s; wrote %s",
                summary["success"], result.kept, result.first_success, summary["final_cost"], summary["wall_s"],
                ", ".join(f"{k} {v['median']:.1f}" for k, v in ms.items()), out)
    return summary


def graph_envs(rt: ServiceRuntime, config: RunConfig, demo: ImitationDemo, presence: WorkerPresence, times: StageTimes,
               failed: Callable[[], str | None] = lambda: None) -> list[GraphEnv]:
    """One ``GraphEnv`` per worker of ``config.rigs``, once every process of its chain is up (liveliness)
    and a reset's graph state has come through (:func:`_chain_ready`)."""
    services = ("sim", "graph") + (("objects",) if config.perception == "learned" else ()) + (("tcn",) if config.cost == "tcn" else ())
    if config.perception == "learned" and demo.weights.point > 0:
        services += ("descriptors",)
    rt.bus.wait_alive([(r, s) for r in config.rigs for s in services], WORKERS_TIMEOUT_S, stop=rt.stop,
                      failed=lambda: failed() and f"a worker failed: {failed()}",
                      what=" (start them with `veg sim --rig RIG [--perception groundtruth]`, `veg graph --rig RIG --demo F` and, for learned "
                           "perception, `veg objects --rig RIG --model M`)")
    envs = []
    for rig in config.rigs:
        states = GraphStates()
        rt.bus.subscribe(keys.graph_state(rig), GraphState, states.on_state, mode="reliable", history=False)

        def status(rig=rig):
            return rt.bus.call_procedure(rig, SIM.status, Empty(), timeout=config.step_timeout_s)

        envs.append(GraphEnv(SimWorker(rt.bus.call, rig, config.step_timeout_s, presence, stop=rt.stop), states, rig, config.task,
                             config.seed, demo.robot_variation(config.variation), demo.dim + (TCN_DIM if config.cost == "tcn" else 0),
                             config.graph_timeout_s, times, status,
                             stop=rt.stop, state_key=keys.graph_state(rig), perception=config.perception))
    _chain_ready(envs, rt.log)
    return envs


def _chain_ready(envs: list[GraphEnv], log, tries: int = 3) -> None:
    """One reset per rig until its graph state comes: the processes are up (liveliness), but a
    subscription may still be reaching its publisher, and a fresh perception process's first
    frame is slow; a rig whose chain gives no valid state in ``tries`` resets raises InvalidStep."""
    for env in envs:
        for attempt in range(tries):
            try:
                env.reset(0)
                break
            except InvalidStep as e:
                if attempt == tries - 1:
                    raise
                log.warning("%s: the chain of %s is not through yet, reset again (%d of %d)", e, env.rig, attempt + 2, tries)


def run_and_report(rt: ServiceRuntime, config: RunConfig, progress: bool, failed: Callable[[], str | None] = lambda: None,
                   stages: dict[str, float] | None = None) -> int:
    """:func:`run`, its summary printed as one JSON line; the exit status: 0 done, 1 failed, 130 interrupted."""
    try:
        summary = run(rt, config, progress=progress, failed=failed, stages=stages)
    except (KeyboardInterrupt, Stopped):
        rt.log.info("interrupted")
        return 130
    except (ServicesAbsent, BusError, BadState, EnvLost) as e:
        rt.log.error("%s (summary.json has the reason)", e)
        return 1
    print(json.dumps(summary))
    if config.graph_chain:
        before = dict(stages or {})
        wall = float(summary.get("wall_s") or 0.0)
        stage_s = ", ".join(f"{k} {v:.0f} s" for k, v in {**before, "learning": wall - sum(before.values())}.items())
        why = "" if summary.get("success") or not summary.get("failed") else f" ({'; '.join(summary['failed'])})"
        print(f"veg imitate: {config.task} {'succeeded' if summary.get('success') else 'did not succeed'} by the simulator's check{why} "
              f"(first success at iteration {summary.get('first_success_iteration')}), {summary.get('wall_s', 0):.0f} s in all: "
              f"{stage_s}; the report is in {config.out_dir}/", file=sys.stderr)
    return 0
