"""PILQR vs LQR-only vs PI2-only on the nonlinear toy, and the update time at VEG size.

1. Iterations to reach a cost threshold on a 2-D point mass with Coulomb + viscous friction
   and saturating forces (``PointMassEnv(max_force=2)``: the simulator clamps actions too),
   tracking a straight path and stopping at the goal (T=30, N=8). All three algorithms run
   with the same seeds and the same initial policy; the figure is the median over seeds
   (a run that never reaches the threshold counts as ``max_iters + 1``). A table for
   several thresholds is printed, since the ranking depends on how fine the threshold is.
2. Milliseconds per PILQR update (dynamics fit incl. GMM prior, LQR with the per-step
   eta search, PI2), rollouts excluded, at T=30, dX=30 (4-D point mass padded), dU=4, N=8.

Ends with one JSON line: pilqr_iters, lqr_iters, pi2_iters, iter_ms (+ context).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from services.controller.config import ControllerConfig
from services.controller.node import ControllerNode, imitate, initial_policy
from services.controller.toy import PaddedEnv, PointMassEnv, reach_cost

ALGS = ("pilqr", "lqr", "pi2")
THRESHOLD = 5.0  # mean total cost; the initial policy costs ~137
TABLE_THRESHOLDS = (20.0, 10.0, 6.0, 5.0, 4.5, 4.0)


def iterations_to(costs: np.ndarray, threshold: float, cap: int) -> int:
    hit = np.nonzero(costs <= threshold)[0]
    return int(hit[0]) if hit.size else cap + 1


def compare(seeds: list[int], max_iters: int) -> dict[str, np.ndarray]:
    dim, T = 2, 30
    cost = reach_cost(dim, T, np.array([1.0, 0.5]))
    curves: dict[str, np.ndarray] = {}
    for alg in ALGS:
        rows = []
        for seed in seeds:
            cfg = ControllerConfig(
                algorithm=alg, rollouts=8, episode_length=T, init_var=(1.0,) * dim, seed=seed
            )
            env = PointMassEnv(dim, coulomb=1.0, max_force=2.0)
            pol0 = initial_policy(cfg, env.reset(seed))
            r = imitate(cfg, [env], cost, n_iterations=max_iters, progress=False, policy=pol0)
            rows.append(r.costs)
        curves[alg] = np.array(rows)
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 seeds, 12 iterations, 6 timed updates (< 30 s)")
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--iters", type=int, default=None)
    args = ap.parse_args()
    n_seeds = args.seeds or (3 if args.quick else 6)
    max_iters = args.iters or (12 if args.quick else 30)
    t_start = time.perf_counter()

    curves = compare(list(range(n_seeds)), max_iters)
    print(f"toy: 2-D point mass, friction + force limit, T=30, N=8, {n_seeds} seeds, <= {max_iters} iterations")
    print("median cost after i updates:")
    for alg, c in curves.items():
        med = np.median(c, axis=0)
        print(f"  {alg:6s}", " ".join(f"{v:6.1f}" for v in med))
    print("median iterations to reach the threshold (cap+1 = not reached):")
    print("  threshold " + " ".join(f"{th:>6g}" for th in TABLE_THRESHOLDS))
    iters: dict[str, int] = {}
    for alg, c in curves.items():
        row = [int(np.median([iterations_to(x, th, max_iters) for x in c])) for th in TABLE_THRESHOLDS]
        print(f"  {alg:9s} " + " ".join(f"{v:6d}" for v in row))
        iters[alg] = int(np.median([iterations_to(x, THRESHOLD, max_iters) for x in c]))
    print(f"at the reported threshold {THRESHOLD:g}: " + ", ".join(f"{a} {iters[a]}" for a in ALGS))

    med_ms, max_ms = time_updates(6 if args.quick else 12)
    print(f"PILQR update at T=30, dX=30, dU=4, N=8: median {med_ms:.0f} ms, max {max_ms:.0f} ms")
    print(f"total bench time {time.perf_counter() - t_start:.1f} s")
    print(json.dumps({
        "pilqr_iters": iters["pilqr"],
        "lqr_iters": iters["lqr"],
        "pi2_iters": iters["pi2"],
        "iter_ms": round(med_ms, 1),
        "iter_ms_max": round(max_ms, 1),
        "threshold": THRESHOLD,
        "max_iters": max_iters,
        "seeds": n_seeds,
    }))


if __name__ == "__main__":
    main()
