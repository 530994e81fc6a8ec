"""``veg experiment fig3``: the paper's Figure 3 in simulation: the per-step cost of VEG and of the
TCN baseline for stacking executions against one demonstration, and how well each separates the
executions that succeed from those that do not (AUROC).

The demonstration: the simulated hand stacking at scene seed 0, seen by the demonstration camera.
The executions (``tools/scripted.py``): per scene seed, ``correct``, ``cluttered`` (3 distractors),
``held`` (never lets go), ``halfway`` (stops with the block in the air) and ``wrong`` (grasps at the
ring), seen by the robot's front camera; the simulator's check says which succeed. VEG's cost is
Eq. 1 on the graph built from the simulator's object poses and the hand (a NAMED ORACLE for
perception: the cost function is what is compared, as bench/graph.py); TCN's is the paper's
``alpha |z - w_t|^2 + beta sqrt(gamma + |z - w_t|^2)`` on the frames, with a TCN model trained for
stacking (``veg train tcn --task stack``, or ``--tcn-model``).

Writes ``fig3.png`` (both costs per step, one line per execution), ``fig3.csv`` (per execution and
step: both costs) and prints one JSON line: ``auroc_veg``, ``auroc_tcn`` (per execution: the mean
cost over steps against failure) and the mean cost per variant.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from tools import scripted as gt

VARIANTS = ("correct", "cluttered", "held", "halfway", "wrong")
SEEDS = (401, 402)  # the executions' scene seeds: used by nothing else
def tcn_cost(z: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Per step the paper's TCN cost, with the constants the controller's TCN cost uses."""
    from services.controller.tcn import ALPHA, BETA, GAMMA

    d2 = np.sum((z - w) ** 2, axis=1)
    return ALPHA * d2 + BETA * np.sqrt(GAMMA + d2)


class _Frames:
    """A SimNode seen through ``scripted_stack``: its front camera rendered at every state."""

    def __init__(self, node) -> None:
        self._node, self.images = node, []

    def __getattr__(self, name):
        return getattr(self._node, name)

    def reset(self, *a, **kw):
        s = self._node.reset(*a, **kw)
        self.images = [self._node.render("front").rgb]
        return s

    def step(self, *a, **kw):
        s = self._node.step(*a, **kw)
        self.images.append(self._node.render("front").rgb)
        return s


def run(model_path: Path, seeds: tuple[int, ...], variants: tuple[str, ...], say=print) -> list[dict]:
    from common.graph.attention import active_blocks, demo_frame, plan
    from common.graph.config import GraphConfig
    from common.graph.nodes import GraphLayout, step_cost
    from common.tasks import get_task
    from services.controller import oracle
    from services.sim.api import SimNode, run_demonstration
    from services.tcn.net import TcnModel

    model = TcnModel.load(model_path)
    cfg, weights = GraphConfig(), get_task("stack").edge_weights
    out = []
    with SimNode() as node:
        truth, demo_imgs = [], []
        for _ in run_demonstration(node, "stack", 0):
            truth.append(node.ground_truth())
            demo_imgs.append(node.render("front").rgb)  # the demo rig's front camera: the demonstration camera
        names, tracks, hand, stamps = oracle.demo_tracks(truth, ("block", "ring"), get_task("stack").dt)
        p = plan(names, tracks, hand, stamps, len(stamps), cfg)
        lay = GraphLayout(names, p.anchor_order(), cfg.wrist_edge)
        w = model.embed(np.stack(demo_imgs))
        for seed in seeds:
            for v in variants:
                n = _Frames(node)
                frames, ok = gt.scripted_stack(n, seed, v)
                veg = np.array([step_cost(demo_frame(p, t), frames[t], lay, active_blocks(lay, p.anchors[t]), weights, cfg).value
                                for t in range(len(frames))])
                tcn = tcn_cost(model.embed(np.stack(n.images)), w)
                out.append({"variant": v, "seed": seed, "success": bool(ok), "veg": veg, "tcn": tcn})
                say(f"{v:9s} seed {seed}: success {ok}, mean cost VEG {np.nanmean(veg):.3f}, TCN {tcn.mean():.3f}")
    return out


def auroc(runs: list[dict], key: str) -> float | None:
    from sklearn.metrics import roc_auc_score

    y = np.array([not r["success"] for r in runs])
    if y.all() or not y.any():
        return None
    return float(roc_auc_score(y, [float(np.nanmean(r[key])) for r in runs]))


def plot(runs: list[dict], path: Path, aurocs: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = dict(zip(VARIANTS, ("tab:green", "tab:olive", "tab:orange", "tab:purple", "tab:red")))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, key, name in ((axes[0], "veg", "VEG (graph cost, Eq. 1)"), (axes[1], "tcn", "TCN (embedding cost)")):
        seen = set()
        for r in runs:
            label = r["variant"] if r["variant"] not in seen else None
            seen.add(r["variant"])
            ax.plot(r[key], color=colours.get(r["variant"], "k"), ls="-" if r["success"] else "--", label=label)
        a = aurocs[f"auroc_{key}"]
        ax.set_title(f"{name}: AUROC {a:.2f}" if a is not None else name)
        ax.set_xlabel("step")
        ax.set_ylabel("cost")
    axes[0].legend(title="execution (dashed: fails the check)", fontsize=8)
    fig.suptitle("Figure 3 in simulation: stacking executions against one demonstration")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="veg experiment fig3", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="out/fig3", help="folder of fig3.png, fig3.csv and the TCN model it trains")
    ap.add_argument("--tcn-model", default="", help="the stacking TCN model (veg train tcn --task stack); empty: trained into --out")
    ap.add_argument("--seeds", default=",".join(map(str, SEEDS)), help="the executions' scene seeds")
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"executions: some of {', '.join(VARIANTS)}")
    a = ap.parse_args(argv)
    try:
        seeds = tuple(int(s) for s in a.seeds.split(",") if s.strip())
    except ValueError:
        ap.error(f"--seeds {a.seeds!r}: comma-separated integers")
    variants = tuple(v.strip() for v in a.variants.split(",") if v.strip())
    bad = [v for v in variants if v not in VARIANTS]
    if bad or not variants or not seeds:
        ap.error(f"--variants {a.variants!r}: some of {', '.join(VARIANTS)}; --seeds: at least one")
    if a.tcn_model and not Path(a.tcn_model).is_file():
        ap.error(f"--tcn-model {a.tcn_model}: no such file")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    model = Path(a.tcn_model) if a.tcn_model else out / "tcn-stack.pt"
    if not model.is_file():
        print(f"veg experiment fig3: training the stacking TCN -> {model}", file=sys.stderr, flush=True)
        r = subprocess.run([sys.executable, "-m", "common.cli", "train", "tcn", "--task", "stack", "--out", str(model), "--no-progress"],
                           stdout=subprocess.PIPE, text=True)
        if r.returncode != 0:
            print(f"veg experiment fig3: veg train tcn failed (exit {r.returncode})", file=sys.stderr)
            return 1
    runs = run(model, seeds, variants, say=lambda s: print(s, file=sys.stderr, flush=True))
    aurocs = {"auroc_veg": auroc(runs, "veg"), "auroc_tcn": auroc(runs, "tcn")}
    with open(out / "fig3.csv", "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["variant", "seed", "success", "step", "veg_cost", "tcn_cost"])
        for r in runs:
            for t, (v, c) in enumerate(zip(r["veg"], r["tcn"])):
                wr.writerow([r["variant"], r["seed"], r["success"], t, f"{v:.6g}", f"{c:.6g}"])
    plot(runs, out / "fig3.png", aurocs)
    mean = {v: {k: round(float(np.mean([np.nanmean(r[k]) for r in runs if r["variant"] == v])), 4) for k in ("veg", "tcn")}
            for v in variants}
    print(json.dumps({**aurocs, "executions": len(runs), "successes": sum(r["success"] for r in runs), "mean_cost": mean,
                      "tcn_model": str(model), "seconds": round(time.perf_counter() - t0, 1)}))
    print(f"veg experiment fig3: AUROC VEG {aurocs['auroc_veg']}, TCN {aurocs['auroc_tcn']}; {out / 'fig3.png'}, {out / 'fig3.csv'}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
