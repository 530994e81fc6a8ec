"""``veg experiment table1``: the paper's Table 1 in simulation, one command.

For each task variant (``plan.VARIANTS``) and method (VEG and its ablations, ``plan.METHODS``),
``--runs`` runs at different seeds, each a ``veg imitate`` of its own (learned perception
throughout unless the method is the named oracle; the simulated hand records the demonstration at
the run's seed and scene), judged by the simulator's success check on the kept policy's
noise-free execution. One run at a time: each already uses every core.

Writes into ``--out`` (default ``out/table1``), after every run: ``runs.csv`` (one row per run),
``table1.csv`` (one row per variant and method: successes, runs, mean iterations to first
success, mean wall seconds), ``table1.md`` (beside the paper's figures) and ``table1.png``. Each
run's folder (``runs/<variant>/<method>/seed<S>/``) has its log, its report and ``result.json``;
a run with ``result.json`` is done, so the command resumes after an interruption where it was.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from common.bus_config import free_port
from common.experiments.plan import METHOD, METHODS, SEED0, VARIANT, VARIANTS, Run, parse_list, plan

RUN_COLUMNS = ("variant", "task", "method", "seed", "success", "status", "first_success_iteration", "iterations",
               "final_object_error_cm", "final_cost", "wall_s", "load", "error")
TABLE_COLUMNS = ("variant", "task", "method", "successes", "runs", "success_rate", "mean_first_success_iteration",
                 "mean_wall_s", "errors", "paper_veg", "paper_tcn")


def _veg(argv: list[str], log: Path) -> int:
    """``veg ARGV`` as its own process, its output appended to ``log``; Ctrl-C or SIGTERM here
    stops it as Ctrl-C does (its summary says so) and is raised as KeyboardInterrupt."""
    with open(log, "a") as f:
        f.write(f"\n$ veg {shlex.join(argv)}\n")
        f.flush()
        # each run on a bus of its own: nothing else on this host's default bus (another run, a demonstration) is mixed in
        env = {**os.environ, "VEG_BUS_PORT": str(free_port())}
        p = subprocess.Popen([sys.executable, "-m", "common.cli", *argv], stdout=f, stderr=subprocess.STDOUT, env=env)
        try:
            return p.wait()
        except KeyboardInterrupt:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=120)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            raise


def result_of(run: Run, code: int, summary: dict, wall_s: float, load: float, log: Path) -> dict:
    err = summary.get("final_object_error_m")
    row = {"variant": run.variant.name, "task": run.variant.task, "method": run.method.name, "seed": run.seed,
           "success": bool(summary.get("success")), "status": summary.get("status") or ("done" if code == 0 else "failed"),
           "first_success_iteration": summary.get("first_success_iteration"), "iterations": summary.get("iterations"),
           "final_object_error_cm": None if err is None else round(100 * err, 2), "final_cost": summary.get("final_cost"),
           "wall_s": round(wall_s, 1), "load": round(load, 1), "error": ""}
    if code != 0:
        row["error"] = f"veg imitate exit {code}: {summary.get('reason') or 'see ' + str(log)}"
    return row


def run_one(run: Run, out: Path, cache: Path, extra: tuple[str, ...]) -> dict:
    """One run, its ``result.json`` written last (write, then rename: a file there is a finished run)."""
    d = run.folder(out)
    d.mkdir(parents=True, exist_ok=True)
    log = d / "log.txt"
    summary = d / "imitate" / "summary.json"
    summary.unlink(missing_ok=True)
    t0 = time.perf_counter()
    code = _veg(run.imitate_argv(out, cache, extra), log)
    s = json.loads(summary.read_text()) if summary.is_file() else {}
    if code == 130:  # interrupted: not a result
        raise KeyboardInterrupt
    row = result_of(run, code, s, time.perf_counter() - t0, os.getloadavg()[0], log)
    tmp = d / "result.json.tmp"
    tmp.write_text(json.dumps(row, indent=2))
    tmp.replace(d / "result.json")
    return row


def done(run: Run, out: Path) -> dict | None:
    """The run's result if it finished before (resume), else None."""
    p = run.folder(out) / "result.json"
    try:
        row = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    return row if isinstance(row, dict) and "success" in row else None


def _mean(xs: list) -> float | None:
    xs = [float(x) for x in xs if x is not None]
    return round(float(np.mean(xs)), 2) if xs else None


def table(rows: list[dict]) -> list[dict]:
    """One row per (variant, method) in the order met: successes of runs, mean first success
    iteration (over the runs that succeeded), mean wall seconds, runs that ended in an error."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["variant"], r["method"]), []).append(r)
    out = []
    for (variant, method), rs in groups.items():
        wins = sum(bool(r["success"]) for r in rs)
        v = VARIANT.get(variant)
        out.append({"variant": variant, "task": rs[0]["task"], "method": method, "successes": wins, "runs": len(rs),
                    "success_rate": round(wins / len(rs), 3),
                    "mean_first_success_iteration": _mean([r["first_success_iteration"] for r in rs if r["success"]]),
                    "mean_wall_s": _mean([r["wall_s"] for r in rs]), "errors": sum(bool(r.get("error")) for r in rs),
                    "paper_veg": v.paper if v else "", "paper_tcn": v.paper_tcn if v else ""})
    return out


def _csv(path: Path, rows: list[dict], columns: tuple[str, ...]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def write_outputs(out: Path, rows: list[dict], skipped: list, extra: tuple[str, ...]) -> None:
    t = table(rows)
    _csv(out / "runs.csv", rows, RUN_COLUMNS)
    _csv(out / "table1.csv", t, TABLE_COLUMNS)
    lines = ["# Table 1 in simulation (`veg experiment table1`)", "",
             f"Simulated Panda, learned perception unless the method says otherwise; seeds from {rows[0]['seed'] if rows else SEED0} "
             "(the 6 cm start perturbation of the paper's section 4). The paper's figures are of a real Baxter, 5 runs each; its "
             "TCN column is the paper's TCN; the method `tcn` is this project's (an EfficientNet-Lite0 trunk in place of Inception)." + (f" Extra `veg imitate` flags: `{shlex.join(extra)}`." if extra else ""), "",
             "| variant | method | successes | mean first success iteration | mean wall s | errors | paper VEG | paper TCN |",
             "|---|---|---|---|---|---|---|---|"]
    for r in t:
        lines.append(f"| {r['variant']} | {r['method']} | {r['successes']}/{r['runs']} | {'-' if r['mean_first_success_iteration'] is None else r['mean_first_success_iteration']} | "
                     f"{'-' if r['mean_wall_s'] is None else r['mean_wall_s']} | {r['errors']} | {r['paper_veg']} | {r['paper_tcn']} |")
    used = dict.fromkeys(r["method"] for r in rows)
    lines += ["", "Iteration 0 is the initial policy, made from the demonstration (where the task starts along the hand's path, "
              "with the gripper cloned): a first success at 0 came before any PILQR update."]
    lines += ["", "Methods: " + "; ".join(f"`{m}`: {METHOD[m].about}" for m in used if m in METHOD) + "."]
    if skipped:
        lines += ["", "Not run: " + "; ".join(f"{v.name} with {m.name} ({why})" for v, m, why in skipped) + "."]
    (out / "table1.md").write_text("\n".join(lines) + "\n")
    _plot(out / "table1.png", t)


def _plot(path: Path, t: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = list(dict.fromkeys(r["variant"] for r in t))
    methods = list(dict.fromkeys(r["method"] for r in t))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * len(variants) + 2), 4.0))
    width = 0.8 / max(1, len(methods))
    for j, m in enumerate(methods):
        got = {r["variant"]: r for r in t if r["method"] == m}
        xs = [i + (j - (len(methods) - 1) / 2) * width for i, v in enumerate(variants) if v in got]
        ys = [got[v]["success_rate"] for v in variants if v in got]
        bars = ax.bar(xs, ys, width, label=m)
        for b, v in zip(bars, [v for v in variants if v in got]):
            ax.annotate(f"{got[v]['successes']}/{got[v]['runs']}", (b.get_x() + b.get_width() / 2, b.get_height()), ha="center",
                        va="bottom", fontsize=8)
    ax.set_xticks(range(len(variants)), variants, rotation=30, ha="right")
    ax.set_ylim(0, 1.15)
    ax.set_ylabel("success rate (simulator's check)")
    ax.set_title("Table 1 in simulation: successes per task variant and method")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _settings_check(out: Path, extra: tuple[str, ...], seed0: int) -> str | None:
    """A folder's runs are comparable only under the same flags: None, or why not."""
    p = out / "experiment.json"
    now = {"imitate_args": list(extra), "seed0": seed0}
    if p.is_file():
        try:
            before = json.loads(p.read_text())
        except ValueError:
            return f"{p} is not JSON: remove it, or use another --out"
        if before != now:
            return (f"{out} holds runs made with {json.dumps(before)}, this command asks for {json.dumps(now)}: the table would mix "
                    "them. Use another --out, or the same flags")
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="veg experiment", description="the paper's experiments in simulation")
    sub = ap.add_subparsers(dest="what", required=True)
    t1 = sub.add_parser("table1", help="Table 1: every task variant x method, --runs seeds each (resumes where it stopped)",
                        description=__doc__.split("\n\n")[1].replace("\n", " "))
    t1.add_argument("--runs", type=int, default=5, help="runs (seeds) per task variant and method (the paper's 5)")
    t1.add_argument("--tasks", default=",".join(v.name for v in VARIANTS), help=f"task variants, comma-separated: {', '.join(VARIANT)}")
    t1.add_argument("--methods", default="veg", help=f"methods, comma-separated: {'; '.join(f'{m.name}: {m.about}' for m in METHODS)}")
    t1.add_argument("--out", default="out/table1", help="folder of the runs and the tables")
    t1.add_argument("--cache", default="", help="veg imitate --cache (default <out>/cache: detectors and parses kept per recording)")
    t1.add_argument("--seed0", type=int, default=SEED0, help="the first run's seed (run k: seed0 + k)")
    t1.add_argument("--imitate-args", default="", help='more flags for every veg imitate, e.g. "--iterations 6"')
    t1.add_argument("--report", action="store_true", help="run nothing: write the tables from the runs of --tasks x --methods "
                                                          "that --out holds finished (rows without a finished run are left out)")
    a = ap.parse_args(argv)
    try:
        variants = parse_list(a.tasks, VARIANT, "tasks")
        methods = parse_list(a.methods, METHOD, "methods")
        runs, skipped = plan(variants, methods, a.runs, a.seed0)
        extra = tuple(shlex.split(a.imitate_args))
    except ValueError as e:
        print(f"veg experiment table1: {e}", file=sys.stderr)
        return 2
    out = Path(a.out)
    cache = Path(a.cache) if a.cache else out / "cache"
    why = _settings_check(out, extra, a.seed0)
    if why:
        print(f"veg experiment table1: {why}", file=sys.stderr)
        return 2
    if not runs:
        print("veg experiment table1: nothing to run: " + "; ".join(w for _, _, w in skipped), file=sys.stderr)
        return 2
    if a.report:
        rows = [r for r in (done(run, out) for run in runs) if r is not None]
        if not rows:
            print(f"veg experiment table1 --report: {out} holds no finished run of these tasks and methods", file=sys.stderr)
            return 2
        write_outputs(out, rows, skipped, extra)
        print(f"veg experiment table1: {len(rows)} of {len(runs)} runs finished; {out / 'table1.md'}", file=sys.stderr)
        return 0
    out.mkdir(parents=True, exist_ok=True)
    (out / "experiment.json").write_text(json.dumps({"imitate_args": list(extra), "seed0": a.seed0}))
    for v, m, w in skipped:
        print(f"not run: {v.name} with {m.name}: {w}", file=sys.stderr)

    def on_term(*_):
        raise KeyboardInterrupt

    before = signal.signal(signal.SIGTERM, on_term)
    rows: list[dict] = []
    t0 = time.perf_counter()
    try:
        for i, run in enumerate(runs):
            row = done(run, out)
            if row is not None:
                print(f"[{i + 1}/{len(runs)}] {run.name}: done before (success {row['success']}), skipped", file=sys.stderr, flush=True)
            else:
                print(f"[{i + 1}/{len(runs)}] {run.name}: running (log {run.folder(out) / 'log.txt'})", file=sys.stderr, flush=True)
                row = run_one(run, out, cache, extra)
                print(f"[{i + 1}/{len(runs)}] {run.name}: success {row['success']}, first success {row['first_success_iteration']}, "
                      f"objects vs demo {row['final_object_error_cm']} cm, {row['wall_s']:.0f} s (load {row['load']})"
                      + (f"  ERROR {row['error']}" if row["error"] else ""), file=sys.stderr, flush=True)
            rows.append(row)
            write_outputs(out, rows, skipped, extra)
    except KeyboardInterrupt:
        print(f"veg experiment table1: interrupted after {len(rows)} of {len(runs)} runs; the same command resumes "
              f"({out / 'table1.md'} has those done)", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, before)
    print(json.dumps({"runs": len(rows), "table": table(rows), "seconds": round(time.perf_counter() - t0, 1), "out": str(out)}))
    print(f"veg experiment table1: {len(rows)} runs; {out / 'table1.md'}, {out / 'table1.csv'}, {out / 'table1.png'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
