"""``veg experiment fig3`` with a TCN model of untrained head (the pipeline, not its figures): the
demonstration and the scripted executions rendered, both costs per step in the CSV, the PNG, and
VEG's cost (ground-truth graph, a named oracle) telling the wrong execution from the correct one."""

import csv
import json

import pytest
import torch

from services.tcn.net import TcnHead, TcnModel, TcnNetConfig

pytestmark = [pytest.mark.process]


def test_fig3_writes_both_costs_per_step_and_their_aurocs(procs, tmp_path):
    torch.manual_seed(0)
    model = TcnModel(TcnHead(TcnNetConfig()), TcnNetConfig(), {"task": "stack"}).save(tmp_path / "tcn.pt")
    out = tmp_path / "fig3"
    r = procs.run_veg("experiment", "fig3", "--tcn-model", str(model), "--seeds", "401", "--variants", "correct,wrong", "--out", str(out),
                      timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.splitlines()[-1])
    assert got["executions"] == 2 and got["successes"] == 1 and got["auroc_veg"] == 1.0 and got["auroc_tcn"] is not None
    rows = list(csv.DictReader(open(out / "fig3.csv")))
    assert list(rows[0]) == ["variant", "seed", "success", "step", "veg_cost", "tcn_cost"]
    from common.tasks import get_task

    assert len(rows) == 2 * (get_task("stack").episode_length + 1)
    assert got["mean_cost"]["wrong"]["veg"] > got["mean_cost"]["correct"]["veg"]
    assert (out / "fig3.png").stat().st_size > 20_000
    bad = procs.run_veg("experiment", "fig3", "--tcn-model", str(tmp_path / "none.pt"), "--out", str(out), timeout=60)
    assert bad.returncode == 2 and "no such file" in bad.stderr
