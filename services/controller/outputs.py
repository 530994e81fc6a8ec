"""What an imitation run leaves in its folder: ``summary.json``, ``costs.json``, ``cost.png``, ``cost_steps.png``
(the graph cost per time step of the start, first-success and kept executions: the paper's Figure 3) and ``policy.npz``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from services.controller.imitation import LoopResult
from services.controller.plot import plot_cost_curve, plot_step_costs


def step_curves(result: LoopResult) -> dict[str, np.ndarray]:
    """Labelled per-step costs of the noise-free executions worth comparing: the start, the first
    success, the kept policy's (those the history has; the same execution once)."""
    rows = {r["iteration"]: r for r in result.history if r.get("step_costs")}
    picks: dict[int, str] = {}
    if rows:
        picks[min(rows)] = "start (iteration 0)" if min(rows) == 0 else f"iteration {min(rows)}"
    if result.first_success is not None and result.first_success in rows:
        picks.setdefault(result.first_success, f"first success (iteration {result.first_success})")
    if result.kept is not None and result.kept in rows:
        picks[result.kept] = f"kept (iteration {result.kept})" + (", first success" if result.kept == result.first_success else "")
    return {label: np.asarray(rows[i]["step_costs"], float) for i, label in sorted(picks.items())}


def write_outputs(out: Path, summary: dict[str, Any], result: LoopResult, title: str) -> Path:
    """The run's files; ``summary`` gets the list of files in the folder (``files``) before it is written."""
    out.mkdir(parents=True, exist_ok=True)
    result.policy.save(out / "policy.npz")
    mean = [r["mean_execution_cost"] for r in result.history]
    (out / "costs.json").write_text(json.dumps({"cost": "graph", "algorithm": result.controller.algorithm,
                                                "costs": result.rollout_costs, "mean_execution_costs": mean}))
    curves = {"mean execution": np.array(mean)}
    rc = np.array([r.get("rollout_cost", np.nan) for r in result.history], float)
    if np.isfinite(rc).any():
        curves["noisy rollouts (mean)"] = rc
    plot_cost_curve(curves, out / "cost.png", title=title)
    steps = step_curves(result)
    if steps:
        plot_step_costs(steps, out / "cost_steps.png", title=f"{title}: per time step")
    summary["files"] = sorted({p.name for p in out.iterdir()} | {"summary.json"})
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    return out
