"""One imitation run over the bus (``veg controller``, ``veg imitate``), free of process wiring:
the ``__main__`` builds the configs and the runtime, this module learns and writes the outputs.

Outputs in ``--out``: ``policy.npz``, ``costs.json``, ``cost.png``, ``summary.json`` and
``final_rollouts.mcap`` (everything the workers published during the final rollouts), and two
pictures: ``paths.png`` (the final rollouts' end-effector paths, top view) and
``final_rollout.png`` (first, middle and last frame of one final rollout). A run that ends
early (an error, Ctrl-C) still writes ``summary.json`` with the reason and what it has.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from common import keys, record
from common.config import to_metadata
from common.errors import BusError, Stopped
from common.liveliness import ServicesAbsent
from common.messages import Header, IterationReport
from common.samples import RawSample
from common.service import ServiceRuntime
from services.controller.config import RunConfig, gripper_schedule
from services.controller.cost import StandInEndEffectorCost
from services.controller.errors import BadState, EnvLost
from services.controller.node import imitate
from services.controller.plot import plot_cost_curve, plot_paths
from services.controller.rollout import EE, SimEnv, SimWorker, WorkerPresence, stand_in_reference

WORKERS_TIMEOUT_S = 120.0  # how long a run waits for its simulators to come up


class FinalRecording:
    """Records the workers' streams (``veg/<rig>/**``) during the final rollouts to an MCAP file.

    Subscribed when the run starts (so the subscriptions have reached every worker long before
    the final rollouts: no sleep needed), recording only between :meth:`start` and :meth:`close`."""

    def __init__(self, rt: ServiceRuntime, path: Path, rigs: tuple[str, ...], metadata: dict[str, dict[str, str]]):
        self.path, self._metadata = path, metadata
        self._sink: record.McapSink | None = None
        self._lock = threading.Lock()
        self._subs = [rt.bus.subscribe(keys.rig_streams(r), None, self._on_sample, mode="reliable", capacity=4096, history=False) for r in rigs]

    def start(self) -> None:
        with self._lock:
            self._sink = record.McapSink(self.path, metadata=self._metadata, overwrite=True)

    def _on_sample(self, sample: RawSample) -> None:  # the subscription's own thread: may write
        with self._lock:
            if self._sink is not None:
                self._sink.write(sample.key, sample.payload, sample.encoding, sample.recv_ns)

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


def run(rt: ServiceRuntime, config: RunConfig, *, progress: bool = True, failed: Callable[[], str | None] = lambda: None) -> dict:
    """One imitation run; returns the summary it also writes to ``<out>/summary.json``."""
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    presence = WorkerPresence(config.rigs)
    watch = rt.bus.watch_alive(lambda tok, alive: tok.service == "sim" and presence.update(tok.rig, tok.instance, alive))
    costs: list[float] = []
    try:
        return _learn(rt, config, out, presence, costs, progress, failed)
    except BaseException as e:
        reason = "interrupted" if isinstance(e, (KeyboardInterrupt, Stopped)) else f"{type(e).__name__}: {e}"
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
        "status": "done", "worker_events": presence.event_dicts(),
        "files": sorted({p.name for p in out.iterdir()} | {"summary.json"}),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    rt.log.info("cost %.4g -> %.4g in %.0f s; wrote %s", summary["initial_cost"], summary["final_cost"], seconds, out)
    return summary


def rollout_sheet(recording: Path, rig: str, png: Path) -> Path | None:
    """A contact sheet (first, middle, last frame) of the first final rollout of ``rig``."""
    from common.preview import contact_sheet, first_episode_frames

    frames = first_episode_frames(recording, keys.camera_rgbd(rig, "front"), keys.sim_episode(rig))
    return contact_sheet(frames, png) if frames else None


def run_and_report(rt: ServiceRuntime, config: RunConfig, progress: bool, failed: Callable[[], str | None] = lambda: None) -> int:
    """:func:`run`, its summary printed as one JSON line; the exit status: 0 done, 1 failed, 130 interrupted."""
    try:
        summary = run(rt, config, progress=progress, failed=failed)
    except (KeyboardInterrupt, Stopped):
        rt.log.info("interrupted")
        return 130
    except (ServicesAbsent, BusError, BadState, EnvLost) as e:
        rt.log.error("%s (summary.json has the reason)", e)
        return 1
    print(json.dumps(summary))
    return 0
