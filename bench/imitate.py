"""The main job on every task: one recorded demonstration in, a skill out, learned perception throughout.

Per task and seed: ``veg demo record`` (the simulated hand, at the seed's scene; once more per task
from a demonstration camera away from the default), then ``veg imitate --task T --demo R.mcap``
(the run's detector trained on the recording, the recording parsed, registered, PILQR with every
service its own process), judged by the simulator's success check on the kept policy's
noise-free execution. Seeds default to 101-103: none trains a shipped model (the hands model's
scene seeds are 1000-1335 and 3000-3047) and none was used to tune the loop.

Prints one line per run (success, first success iteration, final object error, each stage's
seconds, chain ms) and ends with one JSON line: ``runs``, ``success_rate`` per task,
``wall_s_median``, ``chain_ms_median``. ``--quick``: push-straight, one seed, 2 iterations of 4
rollouts (a smoke run, ~2 min; not expected to succeed). Pour's runs train the descriptor model its
point nodes need (cached per scene like the detector). ``--imitate-args`` passes flags on to every
``veg imitate`` (e.g. ``"--path hand"``). Timings are of a shared 2-core machine: the load average is
printed with each run.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TASKS = ("push-straight", "push-straight-grasped", "push-direction-change", "stack", "stack-simple", "pour")
# the demonstration camera of the off-default run: 0.45 m from the workspace centre, 55 degrees up,
# 45 degrees round from the default's azimuth (services/hands/data.py's viewpoint range)
OFF_VIEW = (0.45, 55.0, 45.0)


def _veg(*argv: str, log: Path) -> subprocess.CompletedProcess:
    with open(log, "a") as f:
        f.write(f"\n$ veg {' '.join(argv)}\n")
        f.flush()
        return subprocess.run([sys.executable, "-m", "common.cli", *argv], cwd=ROOT, stdout=subprocess.PIPE, stderr=f, text=True)


def off_view_variation() -> dict:
    from services.hands.data import view_pose

    pose = view_pose(*OFF_VIEW)
    return {"demo_camera": {"eye": list(pose.eye), "target": list(pose.target), "fov_deg": pose.fov_deg}}


def one_run(task: str, seed: int, view: str, out: Path, cache: Path, extra: list[str]) -> dict:
    run_dir = out / f"{task}-seed{seed}-{view}"
    run_dir.mkdir(parents=True, exist_ok=True)
    log = run_dir / "log.txt"
    rec = run_dir / "demo.mcap"
    rec.unlink(missing_ok=True)
    t0 = time.perf_counter()
    variation = off_view_variation() if view == "off" else {}
    r = _veg("demo", "record", "--task", task, "--seed", str(seed), "--variation", json.dumps(variation), "--out", str(rec),
             "--preview", str(run_dir / "demo.png"), log=log)
    record_s = time.perf_counter() - t0
    row = {"task": task, "seed": seed, "view": view, "load": round(os.getloadavg()[0], 1), "record_s": round(record_s, 1)}
    if r.returncode not in (0, 4):  # 4: recorded, with a loss the file names; the parse copes with a missing frame
        return {**row, "success": False, "error": f"veg demo record exit {r.returncode} (see {log})"}
    r = _veg("imitate", "--task", task, "--demo", str(rec), "--seed", str(seed), "--out", str(run_dir / "imitate"),
             "--cache", str(cache), "--no-progress", *extra, log=log)
    summary = run_dir / "imitate" / "summary.json"
    s = json.loads(summary.read_text()) if summary.is_file() else {}
    row.update({"success": bool(s.get("success")), "first_success_iteration": s.get("first_success_iteration"),
                "final_object_error_cm": None if s.get("final_object_error_m") is None else round(100 * s["final_object_error_m"], 2),
                "wall_s": round(time.perf_counter() - t0, 1),
                "stage_s": {k: round(v, 1) for k, v in s.get("stage_s", {}).items()},
                "chain_ms": (s.get("step_ms", {}).get("chain_ms") or {}).get("median"),
                "gripper_schedule": s.get("gripper_schedule")})
    if r.returncode != 0:
        row["error"] = f"veg imitate exit {r.returncode} (see {log})"
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default=",".join(TASKS), help="comma-separated")
    ap.add_argument("--seeds", default="101,102,103", help="comma-separated scene seeds")
    ap.add_argument("--views", default="default,off", help="default: a run per task and seed from the default demonstration camera; "
                    "off: one per task (its first seed) from the off-default camera")
    ap.add_argument("--out", default="out/bench-imitate", help="folder of the runs (each with its log, recording and report)")
    ap.add_argument("--quick", action="store_true", help="push-straight, 1 seed, 2 iterations of 4 rollouts (~2 min)")
    ap.add_argument("--imitate-args", default="", help="more flags for every veg imitate, e.g. \"--path hand\"")
    a = ap.parse_args(argv)
    tasks = ["push-straight"] if a.quick else [t.strip() for t in a.tasks.split(",") if t.strip()]
    bad = [t for t in tasks if t not in TASKS]
    if bad:
        ap.error(f"--tasks: {', '.join(bad)}: expected some of {', '.join(TASKS)}")
    try:
        seeds = [int(s) for s in a.seeds.split(",") if s.strip()][: 1 if a.quick else None]
    except ValueError:
        ap.error(f"--seeds {a.seeds!r}: comma-separated integers")
    extra = (["--iterations", "2", "--rollouts", "4"] if a.quick else []) + shlex.split(a.imitate_args)
    out, t0 = Path(a.out), time.perf_counter()
    cache = out / "cache"
    views = {v.strip() for v in a.views.split(",") if v.strip()}
    if not views or views - {"default", "off"}:
        ap.error(f"--views {a.views!r}: default, off or both")
    plan = ([(t, s, "default") for t in tasks for s in seeds] if "default" in views else []) + \
        ([(t, seeds[0], "off") for t in tasks] if "off" in views and not a.quick else [])
    rows = []
    for i, (task, seed, view) in enumerate(plan):
        row = one_run(task, seed, view, out, cache, extra)
        rows.append(row)
        print(f"[{i + 1}/{len(plan)}] {task} seed {seed} ({view} view, load {row['load']}): success {row['success']}, first success "
              f"{row.get('first_success_iteration')}, final objects vs demo {row.get('final_object_error_cm')} cm, chain "
              f"{row.get('chain_ms')} ms, {row.get('wall_s')} s {row.get('stage_s', {})}" + (f"  ERROR {row['error']}" if "error" in row else ""),
              flush=True)
    rate = {t: f"{sum(r['success'] for r in rows if r['task'] == t)}/{sum(r['task'] == t for r in rows)}" for t in tasks}
    walls = [r["wall_s"] for r in rows if r.get("wall_s")]
    chains = [r["chain_ms"] for r in rows if r.get("chain_ms")]
    print(json.dumps({"runs": rows, "success_rate": rate, "wall_s_median": float(np.median(walls)) if walls else None,
                      "chain_ms_median": float(np.median(chains)) if chains else None, "quick": a.quick,
                      "total_s": round(time.perf_counter() - t0, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
