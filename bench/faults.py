"""Faults during a learned imitation run: each service SIGSTOPped for 12 s (longer than Zenoh's 10 s
lease) and SIGKILLed once, its supervisor left to restart it.

The run: ``veg imitate --task push-straight --record-demo`` (learned perception both sides, 2
workers), with ``veg up recorder`` recording the workers' streams beside it. Once learning has
started, in turn for objects@robot-0, graph@robot-0, sim@robot-1 and the recorder: SIGSTOP, 12 s,
SIGCONT, wait until it works again; then SIGKILL, wait until its restarted copy works. Recovery
time (``recovery_s``) is from SIGCONT (or the kill) until the service is back on the bus (its
liveliness token; a new instance after a kill); ``working_s`` until its output flows again: a new
detection (objects), graph state (graph), robot state (sim) heard after the fault, or the
recorder's file growing, which includes when the controller next uses that worker. From the run's ``summary.json``: whether it completed, its ``faults`` (rollouts and
mean executions redone, services lost and back). Frames lost from the recording: the frames the
simulators say they published (``sim.status``) minus those in the recording's series.

    python bench/faults.py [--quick] [--out DIR]

Last line JSON: ``recovered`` (every fault recovered), ``max_recovery_s``, ``invalid_rollouts``
(rollouts and mean executions redone), ``lost_frames_recorded``, ``completed``, per fault its
figures. Targets: all recovered, ``max_recovery_s`` <= 5, ``lost_frames_recorded`` 0, completed.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common import keys  # noqa: E402
from common.bus import Bus, BusConfig  # noqa: E402
from common.bus_config import free_port  # noqa: E402

PAUSE_S = 12.0  # longer than Zenoh's 10 s lease
RECORDED_RIGS = ("robot-0", "robot-1")
TARGETS = (("objects@robot-0", keys.objects_detections("robot-0", "front")), ("graph@robot-0", keys.graph_state("robot-0")),
           ("sim@robot-1", keys.sim_robot_state("robot-1")), ("recorder", None))


class Lines:
    """A process's output lines as they come, and the pids its launcher prints."""

    def __init__(self, proc: subprocess.Popen, log: Path):
        self.lines: list[str] = []
        self._log = open(log, "w")
        threading.Thread(target=self._pump, args=(proc,), daemon=True).start()

    def _pump(self, proc) -> None:
        for line in proc.stdout:
            self.lines.append(line)
            self._log.write(line)
            self._log.flush()

    def pid(self, name: str, after: int = 0) -> int | None:
        """The newest pid the launcher printed for ``name`` (``started NAME (pid N)``)."""
        pids = [int(m.group(1)) for x in self.lines[after:] if (m := re.search(rf"started {re.escape(name)} \(pid (\d+)\)", x))]
        return pids[-1] if pids else None

    def has(self, text: str) -> bool:
        return any(text in x for x in self.lines)


class Heard:
    """The newest receive time per key this process hears."""

    def __init__(self, bus: Bus):
        from common.recording.header import read_seq

        self.last: dict[str, float] = {}
        self.frames: dict[tuple[str, int], float] = {}  # (key, seq) of every frame this process heard -> when (monotonic s)
        for _, key in TARGETS:
            if key:
                bus.subscribe(key, None, lambda s, key=key: self.last.__setitem__(key, time.monotonic()), mode="reliable", history=False)
        for rig in RECORDED_RIGS:  # the rigs the recorder records (not the demonstration's, which veg demo record keeps)
            bus.subscribe(f"veg/{rig}/camera/*/rgbd", None, lambda s: self.frames.setdefault((s.key, read_seq(s.payload)), time.monotonic()), mode="reliable",
                          history=False)

    def since(self, key: str, t: float) -> bool:
        return self.last.get(key, 0.0) > t


def recorder_works(bus: Bus, rec: Path, t: float) -> bool:
    alive = any(tok.service == "recorder" for tok in bus.alive(timeout=0.5))
    files = sorted(rec.parent.glob(rec.stem + "*.mcap"))
    return alive and any(f.stat().st_mtime > time.time() - (time.monotonic() - t) for f in files)


def recorded_frames(rec: Path) -> set[tuple[str, int]]:
    from common.recording.header import read_seq
    from common.recording.reader import read_series

    try:
        return {(r.key, read_seq(r.payload)) for r in read_series(rec) if r.key.endswith("/rgbd")}
    except FileNotFoundError:
        return set()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="SIGKILL only (no 12 s pauses), fewer iterations")
    parser.add_argument("--out", default="out/bench-faults", help="folder of the run and the recording")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("rec*.mcap"):
        old.unlink()
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("VEG_BUS_")} | {"VEG_BUS_PORT": str(port), "PYTHONUNBUFFERED": "1",
                                                                                  "PYTHONPATH": str(ROOT)}
    veg = [sys.executable, "-m", "common.cli"]
    iterations = "6" if args.quick else "10"
    rec = out / "rec.mcap"
    imitate = subprocess.Popen([*veg, "imitate", "--task", "push-straight", "--record-demo", "--out", str(out / "run"), "--cache", str(out / "cache"),
                                "--iterations", iterations, "--no-progress"], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    run_lines = Lines(imitate, out / "imitate.log")
    recorder = subprocess.Popen([*veg, "up", "recorder", "--args", f"recorder=--out {rec} --rigs {' '.join(RECORDED_RIGS)} --no-views"], cwd=ROOT, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rec_lines = Lines(recorder, out / "recorder.log")
    results: list[dict] = []
    t0 = time.monotonic()
    try:
        with Bus(BusConfig(port=port)) as bus:
            heard = Heard(bus)
            while not run_lines.has("cost: GRAPH"):
                if imitate.poll() is not None or time.monotonic() - t0 > 1800:
                    raise SystemExit(f"the run did not start learning; see {out / 'imitate.log'}")
                time.sleep(0.5)
            print(f"learning started after {time.monotonic() - t0:.0f} s; faults begin", flush=True)
            time.sleep(5.0)
            kinds = ("kill",) if args.quick else ("stop", "kill")
            for name, key in TARGETS:
                for kind in kinds:
                    lines = rec_lines if name == "recorder" else run_lines
                    pid = lines.pid(name)
                    if pid is None or imitate.poll() is not None:
                        results.append({"service": name, "fault": kind, "injected": False, "recovered": False, "recovery_s": None})
                        continue
                    n_before = len(lines.lines)
                    if kind == "stop":
                        os.kill(pid, signal.SIGSTOP)
                        time.sleep(PAUSE_S)
                        os.kill(pid, signal.SIGCONT)
                    else:
                        os.kill(pid, signal.SIGKILL)
                    t_fault = time.monotonic()
                    deadline = t_fault + 60.0
                    service, _, rig = name.partition("@")
                    before = {t.instance for t in bus.alive(timeout=0.5) if t.service == service and t.rig == (rig or "robot")}
                    up_s = working_s = None
                    while time.monotonic() < deadline and imitate.poll() is None and working_s is None:
                        if kind == "kill" and lines.pid(name, n_before) is None:
                            time.sleep(0.05)
                            continue  # not restarted yet
                        if up_s is None:  # the service back on the bus: its token (a new instance after a kill)
                            now = {t.instance for t in bus.alive(timeout=0.5) if t.service == service and t.rig == (rig or "robot")}
                            if now and (kind == "stop" or now - before):
                                up_s = time.monotonic() - t_fault
                        if up_s is not None and (recorder_works(bus, rec, t_fault) if key is None else heard.since(key, t_fault)):
                            working_s = time.monotonic() - t_fault  # and its output flowing again (the controller's use of it included)
                        time.sleep(0.05)
                    ok = up_s is not None and working_s is not None
                    r = {"service": name, "fault": "SIGSTOP 12 s" if kind == "stop" else "SIGKILL", "injected": True, "recovered": ok,
                         "at_s": round(t_fault - t0, 1),
                         "recovery_s": round(up_s, 2) if up_s is not None else None, "working_s": round(working_s, 2) if working_s is not None else None}
                    results.append(r)
                    print(f"{name:>16} {r['fault']:>12}: " + (f"back on the bus in {r['recovery_s']:.2f} s, its output again after {r['working_s']:.2f} s"
                                                            if ok else f"NOT recovered ({r})"), flush=True)
                    time.sleep(3.0)
            code = imitate.wait(timeout=3600)
    finally:
        if imitate.poll() is None:
            imitate.send_signal(signal.SIGINT)
            imitate.wait(timeout=120)
        recorder.send_signal(signal.SIGINT)
        try:
            recorder.wait(timeout=60)
        except subprocess.TimeoutExpired:
            recorder.kill()
    summary_path = out / "run" / "summary.json"
    s = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    counts = s.get("fault_counts", {})
    invalid = counts.get("rollout_redone", 0) + counts.get("mean_execution_redone", 0)
    recorded = recorded_frames(rec)
    missing = sorted((t - t0, k, q) for (k, q), t in heard.frames.items() if (k, q) not in recorded)
    lost = len(missing)  # frames on the bus while the recorder ran that its files lack
    for t, k, q in missing[:40]:  # when, against the faults' times (at_s), to say which fault lost them
        print(f"  not recorded: {k} seq {q}, heard at {t:.1f} s")
    injected = [r for r in results if r["injected"]]
    rec_s = [r["recovery_s"] for r in injected if r["recovery_s"] is not None]
    print(f"run: exit {code}, status {s.get('status')}, success {s.get('success')}, faults {counts}")
    print(f"recording: {len(recorded)} frames in {rec} and its series; this process heard {len(heard.frames)} on the bus, "
          f"{lost} of them are not in the recording")
    print(json.dumps({"recovered": bool(injected) and all(r["recovered"] for r in injected) and len(injected) == len(results),
                      "max_recovery_s": max(rec_s) if rec_s else None, "invalid_rollouts": invalid, "lost_frames_recorded": lost, "lost_at_s": [round(t, 1) for t, _, _ in missing[:200]],
                      "completed": code == 0 and s.get("status") == "done", "faults": results, "fault_counts": counts,
                      "seconds": round(time.monotonic() - t0, 1), "quick": args.quick}))


if __name__ == "__main__":
    main()
