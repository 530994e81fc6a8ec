"""What an imitation run leaves in its folder: ``summary.json``, ``costs.json``, ``cost.png`` and ``policy.npz``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from services.controller.imitation import LoopResult
from services.controller.plot import plot_cost_curve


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
    summary["files"] = sorted({p.name for p in out.iterdir()} | {"summary.json"})
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    return out
