"""PILQR against its ablations and baselines on two nonlinear toys, and the update time.

1. Iterations to reach a cost threshold on a 2-D point mass (T=30, N=8) tracking a straight
   path and stopping at the goal, with saturating forces (``max_force=2``), on two toys:
   ``friction`` (Coulomb + viscous friction; threshold 5) and ``wall`` (the same with a rigid
   wall at x = 0.9 in front of the goal at x = 1: the mass ends pressed against it, an
   inelastic contact, a discontinuity the fitted linear model gets wrong where samples
   straddle it; the cost floor is higher, threshold 5.6). Every variant runs with the same seeds and
   the same initial policy; a run that never reaches the threshold counts as
   ``max_iters + 1``. Rows:

   - ``pilqr``: the project's PILQR (per-step KL, residual step rule, PI2 on the residual);
   - ``no_pi2``: PILQR without PI2 (the LQR policy as is: LQR with PILQR's step rule);
   - ``pi2_full``: PILQR with PI2 weighting by the full cost instead of the residual;
   - ``no_step_rule``: PILQR with the step multiplier fixed at 1;
   - ``lqr``: LQR-only with per-step KL bounds and GPS's improvement step rule;
   - ``lqr_total_kl``: GPS's default LQR (one KL bound on the whole trajectory, constant
     multiplier bounds 0.01 and 10);
   - ``pi2``: PI2-only.

   Printed per toy: the median cost curve, the per-seed iteration counts at the threshold
   and the true median (e.g. 4.5), and a table over several thresholds.
2. Milliseconds per PILQR update (dynamics fit incl. GMM prior, LQR with the per-step eta
   search, PI2), rollouts excluded, at T=30, dX=30 (4-D point mass padded), dU=4, N=8.

Ends with one JSON line: pilqr_iters, lqr_iters, pi2_iters (medians on the friction toy),
pilqr_median, lqr_median, lqr_total_kl_median, no_pi2_median, no_step_rule_median,
pi2_full_median, final_cost per variant, the wall toy's figures under "wall", iter_ms
(+ context).
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

from services.controller.config import ControllerConfig
from services.controller.node import ControllerNode, imitate, initial_policy
from services.controller.toy import PaddedEnv, PointMassEnv, reach_cost

VARIANTS: dict[str, dict[str, Any]] = {
    "pilqr": {},
    "no_pi2": dict(pi2_cost="none"),
    "pi2_full": dict(pi2_cost="full"),
    "no_step_rule": dict(step_rule="const"),
    "lqr": dict(algorithm="lqr"),
    "lqr_total_kl": dict(algorithm="lqr", kl_mode="total", min_step_mult_final=None, max_step_mult_final=None),
    "pi2": dict(algorithm="pi2"),
}
TOYS: dict[str, tuple[dict[str, Any], float, tuple[float, ...]]] = {
    # name: (PointMassEnv arguments, reported threshold, table thresholds)
    "friction": (dict(coulomb=1.0, max_force=2.0), 5.0, (20.0, 10.0, 6.0, 5.0, 4.5, 4.0)),
    "wall": (dict(coulomb=1.0, max_force=2.0, wall_x=0.9), 5.6, (20.0, 10.0, 7.0, 6.0, 5.6, 5.4)),
}


def iterations_to(costs: np.ndarray, threshold: float, cap: int) -> int:
    hit = np.nonzero(costs <= threshold)[0]
    return int(hit[0]) if hit.size else cap + 1


def compare(toy: dict[str, Any], seeds: list[int], max_iters: int) -> dict[str, np.ndarray]:
    dim, T = 2, 30
    cost = reach_cost(dim, T, np.array([1.0, 0.5]))
    curves: dict[str, np.ndarray] = {}
    for name, overrides in VARIANTS.items():
        rows = []
        for seed in seeds:
            cfg = ControllerConfig(rollouts=8, episode_length=T, init_var=(1.0,) * dim, seed=seed, **overrides)
            env = PointMassEnv(dim, **toy)
            pol0 = initial_policy(cfg, env.reset(seed))
            r = imitate(cfg, [env], cost, n_iterations=max_iters, progress=False, policy=pol0)
            rows.append(r.costs)
        curves[name] = np.array(rows)
    return curves


def time_updates(n_updates: int) -> tuple[float, float]:
    dim, T, dX = 4, 30, 30
    env = PaddedEnv(PointMassEnv(dim, coulomb=1.0, max_force=2.0), dX)
    cost = reach_cost(dim, T, np.array([1.0, 0.5, -0.5, 0.2]))
    cfg = ControllerConfig(algorithm="pilqr", rollouts=8, episode_length=T, init_var=(1.0,) * dim, seed=0)
    node = ControllerNode(cfg, [env], cost)
    ms = []
    for _ in range(n_updates):
        samples = node.collect()
        t0 = time.perf_counter()
        node.policy, _ = node.optimizer.update(node.policy, samples, cost)
        ms.append(1e3 * (time.perf_counter() - t0))
    return float(np.median(ms)), float(np.max(ms))


def report(toy: str, threshold: float, table: tuple[float, ...], curves: dict[str, np.ndarray], max_iters: int) -> tuple[dict[str, float], dict[str, float]]:
    print(f"\n== toy {toy}: median cost after i updates")
    for name, c in curves.items():
        print(f"  {name:13s}", " ".join(f"{v:6.1f}" for v in np.median(c, axis=0)))
    print(f"iterations to cost <= {threshold:g} per seed (cap+1 = {max_iters + 1}: not reached), median, mean:")
    med: dict[str, float] = {}
    for name, c in curves.items():
        its = np.array([iterations_to(x, threshold, max_iters) for x in c])
        med[name] = float(np.median(its))
        print(f"  {name:13s} {' '.join(f'{i:2d}' for i in its)}   median {med[name]:g}, mean {its.mean():.2f}")
    print("median iterations over thresholds:")
    print("  threshold     " + " ".join(f"{th:>6g}" for th in table))
    for name, c in curves.items():
        row = [float(np.median([iterations_to(x, th, max_iters) for x in c])) for th in table]
        print(f"  {name:13s} " + " ".join(f"{v:6g}" for v in row))
    # Where the runs settle: mean cost of the last 3 measurements per seed, median over seeds.
    final = {name: float(np.median(c[:, -3:].mean(axis=1))) for name, c in curves.items()}
    print("final cost (last 3 iterations' mean per seed, median over seeds):")
    print("  " + ", ".join(f"{n} {v:.2f}" for n, v in final.items()))
    return med, final


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 seeds, 6 iterations, 4 timed updates (< 30 s)")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per variant (default 12, quick 2)")
    ap.add_argument("--iters", type=int, default=None, help="updates per run (default 20, quick 6)")
    args = ap.parse_args()
    n_seeds = args.seeds or (2 if args.quick else 12)
    max_iters = args.iters or (6 if args.quick else 20)
    if n_seeds < 1 or max_iters < 1:
        ap.error("--seeds and --iters must be >= 1")
    t_start = time.perf_counter()
    print(f"2-D point mass, T=30, N=8, {n_seeds} seeds, <= {max_iters} iterations")
    meds: dict[str, dict[str, float]] = {}
    finals: dict[str, dict[str, float]] = {}
    for toy, (params, threshold, table) in TOYS.items():
        meds[toy], finals[toy] = report(toy, threshold, table, compare(params, list(range(n_seeds)), max_iters), max_iters)

    med_ms, max_ms = time_updates(4 if args.quick else 12)
    print(f"\nPILQR update at T=30, dX=30, dU=4, N=8: median {med_ms:.0f} ms, max {max_ms:.0f} ms")
    print(f"total bench time {time.perf_counter() - t_start:.1f} s")
    f = meds["friction"]
    print(json.dumps({
        "pilqr_iters": f["pilqr"],
        "lqr_iters": f["lqr"],
        "pi2_iters": f["pi2"],
        **{f"{name}_median": f[name] for name in VARIANTS if name != "pi2"},
        "final_cost": {k: round(v, 2) for k, v in finals["friction"].items()},
        "wall": {**{f"{name}_median": v for name, v in meds["wall"].items()},
                 "final_cost": {k: round(v, 2) for k, v in finals["wall"].items()}},
        "iter_ms": round(med_ms, 1),
        "iter_ms_max": round(max_ms, 1),
        "threshold": TOYS["friction"][1],
        "wall_threshold": TOYS["wall"][1],
        "max_iters": max_iters,
        "seeds": n_seeds,
    }))


if __name__ == "__main__":
    main()
