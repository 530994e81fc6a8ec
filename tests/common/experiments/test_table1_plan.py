"""``veg experiment table1`` without processes: the plan (variants, methods, seeds), resume, the tables,
and refusals before any run (a fake ``veg imitate`` writes each run's summary)."""

import csv
import json

import pytest

from common.experiments import table1
from common.experiments.plan import METHOD, SEED0, VARIANT, plan

pytestmark = pytest.mark.unit


def fake_veg(calls, success=lambda argv: True, code=0):
    def veg(argv, log):
        calls.append(argv)
        out = argv[argv.index("--out") + 1]
        seed = int(argv[argv.index("--seed") + 1])
        from pathlib import Path

        Path(out).mkdir(parents=True, exist_ok=True)
        ok = success(argv)
        (Path(out) / "summary.json").write_text(json.dumps({"success": ok, "first_success_iteration": seed % 3 + 1 if ok else None,
                                                            "iterations": 10, "final_object_error_m": 0.004, "final_cost": 1.5,
                                                            "status": "done"}))
        return code
    return veg


def test_the_plan_has_each_variant_and_method_at_the_seeds_and_leaves_out_what_is_no_ablation():
    runs, skipped = plan([VARIANT["push-straight"], VARIANT["pour-tall-can"]], [METHOD["veg"], METHOD["no-points"]], 2)
    assert [r.name for r in runs] == ["push-straight/veg/seed301", "push-straight/veg/seed302", "pour-tall-can/veg/seed301",
                                      "pour-tall-can/veg/seed302", "pour-tall-can/no-points/seed301", "pour-tall-can/no-points/seed302"]
    assert [(v.name, m.name) for v, m, _ in skipped] == [("push-straight", "no-points")]
    argv = runs[-1].imitate_argv(__import__("pathlib").Path("o"), __import__("pathlib").Path("c"))
    assert argv[argv.index("--task") + 1] == "pour" and json.loads(argv[argv.index("--variation") + 1]) == {"can": "tall_can"}
    assert argv[argv.index("--edge-weight") + 1] == "point=0" and "--record-demo" in argv
    oracle = plan([VARIANT["stack-square"]], [METHOD["oracle"]], 1)[0][0].imitate_argv(__import__("pathlib").Path("o"), __import__("pathlib").Path("c"))
    assert "--record-demo" not in oracle and oracle[oracle.index("--perception") + 1] == "groundtruth"
    with pytest.raises(ValueError, match="--runs 0"):
        plan([VARIANT["stack"]], [METHOD["veg"]], 0)


def test_a_resumed_table_skips_finished_runs_and_redoes_the_unfinished(tmp_path, monkeypatch, capsys):
    calls = []
    monkeypatch.setattr(table1, "_veg", fake_veg(calls, success=lambda argv: argv[argv.index("--seed") + 1] != "302"))
    args = ["table1", "--runs", "3", "--tasks", "push-straight,stack", "--methods", "veg,lqr", "--out", str(tmp_path / "t")]
    assert table1.main(args) == 0
    assert len(calls) == 12
    rows = list(csv.DictReader(open(tmp_path / "t" / "table1.csv")))
    assert list(rows[0]) == list(table1.TABLE_COLUMNS)
    assert [(r["variant"], r["method"], r["successes"], r["runs"]) for r in rows] == [
        ("push-straight", "veg", "2", "3"), ("push-straight", "lqr", "2", "3"), ("stack", "veg", "2", "3"), ("stack", "lqr", "2", "3")]
    assert rows[0]["mean_first_success_iteration"] == "1.5"  # of the successes, seeds 301 and 303: 301 % 3 + 1 = 2, 303 % 3 + 1 = 1
    assert rows[0]["paper_veg"] == "5/5" and rows[2]["paper_tcn"] == "0/5"
    assert len(list(csv.DictReader(open(tmp_path / "t" / "runs.csv")))) == 12
    assert (tmp_path / "t" / "table1.png").stat().st_size > 10_000 and "| push-straight | veg | 2/3 |" in (tmp_path / "t" / "table1.md").read_text()
    # one run's result lost (as if it was interrupted): only it runs again
    (tmp_path / "t" / "runs" / "stack" / "lqr" / "seed302" / "result.json").unlink()
    calls.clear()
    assert table1.main(args) == 0
    assert [(c[c.index("--task") + 1], c[c.index("--seed") + 1], "--algorithm" in c) for c in calls] == [("stack", "302", True)]
    assert capsys.readouterr().err.count("done before") == 11
    # one more seed: only the new runs
    calls.clear()
    assert table1.main([*args[:2], "4", *args[3:]]) == 0
    assert sorted({c[c.index("--seed") + 1] for c in calls}) == [str(SEED0 + 3)] and len(calls) == 4


def test_an_interrupted_run_leaves_no_result_and_a_failed_one_is_counted_with_its_error(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(table1, "_veg", fake_veg(calls, code=130))
    args = ["table1", "--runs", "1", "--tasks", "push-straight", "--out", str(tmp_path / "t")]
    assert table1.main(args) == 130
    assert not list((tmp_path / "t").rglob("result.json"))
    monkeypatch.setattr(table1, "_veg", fake_veg(calls, success=lambda argv: False, code=1))
    assert table1.main(args) == 0
    (row,) = csv.DictReader(open(tmp_path / "t" / "runs.csv"))
    assert row["success"] == "False" and row["error"].startswith("veg imitate exit 1")
    (agg,) = csv.DictReader(open(tmp_path / "t" / "table1.csv"))
    assert agg["successes"] == "0" and agg["errors"] == "1"


def test_refusals_come_before_any_run(tmp_path, monkeypatch, capsys):
    calls = []
    monkeypatch.setattr(table1, "_veg", fake_veg(calls))
    out = str(tmp_path / "t")
    for args, said in ((["--tasks", "push"], "unknown push"), (["--methods", "tcn2"], "unknown tcn2"), (["--runs", "0"], "--runs 0"),
                       (["--tasks", "stack", "--methods", "no-points"], "nothing to run")):
        assert table1.main(["table1", "--out", out, *args]) == 2
        assert said in capsys.readouterr().err
    assert table1.main(["table1", "--runs", "1", "--tasks", "stack", "--out", out, "--imitate-args", "--iterations 2"]) == 0
    assert table1.main(["table1", "--runs", "1", "--tasks", "stack", "--out", out, "--imitate-args", "--iterations 3"]) == 2
    assert "would mix them" in capsys.readouterr().err
    assert len(calls) == 1


def test_report_writes_the_table_of_the_finished_runs_and_runs_nothing(tmp_path, monkeypatch, capsys):
    calls = []
    monkeypatch.setattr(table1, "_veg", fake_veg(calls))
    out = str(tmp_path / "t")
    assert table1.main(["table1", "--runs", "1", "--tasks", "push-straight", "--methods", "veg", "--out", out]) == 0
    assert table1.main(["table1", "--runs", "1", "--tasks", "stack", "--methods", "lqr", "--out", out]) == 0
    assert "| stack | lqr |" in (tmp_path / "t" / "table1.md").read_text()
    assert "| push-straight | veg |" not in (tmp_path / "t" / "table1.md").read_text()  # a run's table has its own rows only
    calls.clear()
    assert table1.main(["table1", "--runs", "2", "--tasks", "push-straight,stack", "--methods", "veg,lqr", "--out", out, "--report"]) == 0
    assert calls == []
    rows = list(csv.DictReader(open(tmp_path / "t" / "table1.csv")))
    assert [(r["variant"], r["method"], r["runs"]) for r in rows] == [("push-straight", "veg", "1"), ("stack", "lqr", "1")]
    assert "2 of 8 runs finished" in capsys.readouterr().err
    assert table1.main(["table1", "--tasks", "pour", "--out", out, "--report"]) == 2
