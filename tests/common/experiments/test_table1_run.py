"""``veg experiment table1 --runs 1 --tasks push-straight --methods veg`` for real, on a tiny budget
(a detector of 120 steps, one PILQR iteration of two rollouts, one worker): the demonstration recorded,
``veg imitate`` run as its own process, the tables written; run again, the finished row is skipped."""

import csv
import json

import pytest

from common.experiments.table1 import RUN_COLUMNS, TABLE_COLUMNS

pytestmark = [pytest.mark.process, pytest.mark.train]

TINY = "--objects-steps 120 --iterations 1 --rollouts 2 --workers 1"


def test_one_run_of_table1_writes_the_tables_and_a_resumed_run_skips_it(procs, tmp_path):
    out = tmp_path / "t1"
    argv = ("experiment", "table1", "--runs", "1", "--tasks", "push-straight", "--methods", "veg", "--out", str(out), "--imitate-args", TINY)
    r = procs.run_veg(*argv, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    (row,) = csv.DictReader(open(out / "table1.csv"))
    assert tuple(row) == TABLE_COLUMNS
    assert (row["variant"], row["method"], row["runs"], row["paper_veg"]) == ("push-straight", "veg", "1", "5/5")
    assert row["successes"] in ("0", "1") and float(row["mean_wall_s"]) > 0 and row["errors"] == "0"
    (run,) = csv.DictReader(open(out / "runs.csv"))
    assert tuple(run) == RUN_COLUMNS and run["seed"] == "301" and run["error"] == ""
    run_dir = out / "runs" / "push-straight" / "veg" / "seed301"
    s = json.loads((run_dir / "imitate" / "summary.json").read_text())
    assert s["seed"] == 301 and s["perception"] == "learned" and s["demo_perception"] == "learned" and s["iterations"] == 1
    assert (run_dir / "imitate" / "demo.mcap").is_file() and (out / "table1.png").is_file()
    result = (run_dir / "result.json").read_text()
    r2 = procs.run_veg(*argv, timeout=120)
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert "done before" in r2.stderr and "running" not in r2.stderr
    assert (run_dir / "result.json").read_text() == result and json.loads(r2.stdout.splitlines()[-1])["seconds"] < 10
