"""Cost curve of an imitation run as a PNG."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_cost_curve(
    costs: np.ndarray | dict[str, np.ndarray], path: str | Path, title: str = "imitation cost"
) -> Path:
    """Mean rollout cost per iteration; several curves when given a dict of label -> costs."""
    curves = costs if isinstance(costs, dict) else {"cost": costs}
    fig, ax = plt.subplots(figsize=(6, 4))
    try:
        for label, c in curves.items():
            c = np.asarray(c, float)
            ax.plot(np.arange(len(c)), c, marker="o", ms=3, label=label)
        ax.set_xlabel("iteration")
        ax.set_ylabel("mean rollout cost")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        if len(curves) > 1:
            ax.legend()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=100, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path
