"""Cost curves (per iteration; per time step, the paper's Figure 3) and end-effector paths of an imitation run as PNGs.

Figures are drawn on matplotlib's object-oriented ``Figure`` (Agg canvas), imported when a
plot is made: importing this module neither imports matplotlib nor sets its backend.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def _figure(size: tuple[float, float]) -> tuple["Figure", object]:
    from matplotlib.figure import Figure  # lazily: matplotlib costs ~0.3 s to import

    fig = Figure(figsize=size)
    return fig, fig.subplots()


def _curves(curves: dict[str, np.ndarray], path: str | Path, title: str, xlabel: str, ylabel: str,
            size: tuple[float, float], ms: float, legend: bool) -> Path:
    """One line per labelled curve against its index (integer ticks), saved as a PNG."""
    fig, ax = _figure(size)
    try:
        for label, c in curves.items():
            c = np.asarray(c, float)
            ax.plot(np.arange(len(c)), c, marker="o", ms=ms, label=label)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        _integer_ticks(ax)
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        if legend:
            ax.legend()
        return _save(fig, path)
    finally:
        fig.clear()


def plot_cost_curve(
    costs: np.ndarray | dict[str, np.ndarray], path: str | Path, title: str = "imitation cost"
) -> Path:
    """Mean rollout cost per iteration; several curves when given a dict of label -> costs."""
    curves = costs if isinstance(costs, dict) else {"cost": costs}
    return _curves(curves, path, title, "iteration", "mean rollout cost", (6, 4), 3, len(curves) > 1)


def plot_step_costs(curves: dict[str, np.ndarray], path: str | Path, title: str = "graph cost per time step") -> Path:
    """The paper's Figure 3 for a run: the graph cost l_t of noise-free executions against the
    demonstration, per time step, one curve per labelled execution (e.g. the start, the kept policy)."""
    return _curves(curves, path, title, "time step", "graph cost $l_t$", (7, 4), 2.5, True)


def _integer_ticks(ax) -> None:
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def plot_paths(paths: np.ndarray, reference: np.ndarray, path: str | Path, title: str = "end-effector paths") -> Path:
    """Top view (x, y) of rollouts' end-effector paths (N, T, 3) against a reference (T, 3)."""
    paths, reference = np.asarray(paths, float), np.asarray(reference, float)
    fig, ax = _figure((5, 5))
    try:
        for i, p in enumerate(paths):
            ax.plot(p[:, 0], p[:, 1], color="tab:blue", alpha=0.5, lw=1, label="rollouts" if i == 0 else None)
        ax.plot(reference[:, 0], reference[:, 1], color="tab:red", lw=2, ls="--", label="reference")
        ax.scatter(reference[-1, 0], reference[-1, 1], color="tab:red", zorder=3)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend()
        return _save(fig, path)
    finally:
        fig.clear()


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    return path
