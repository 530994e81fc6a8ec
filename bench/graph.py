"""The graph's cost on its own: milliseconds per graph step (and, with the simulator, Figure 3 as a number).

1. ``step_ms``: one episode of T=30 steps against a demonstration of 3 objects + hand
   (60 frames at 10 Hz) — attention and resampling once per demonstration, then per step the
   gripper nodes by forward kinematics, 20 point nodes sampled / matched (320x240x4
   descriptor images) / lifted, the state vector; then the smoothed cost with its gradient and
   Gauss-Newton Hessian over the episode (``GraphCost.eval``). Total / T, median over repeats.
   Perception itself (detectors, descriptor network) is not in this figure.
2. ``auroc``, ``clutter_delta``, ``wrong_delta`` (``--sim``): see ``bench/graph_sim.py``; without
   ``--sim`` they are null (not measured).

Ends with one JSON line: step_ms, step_ms_max, auroc, clutter_delta, wrong_delta, chain_ms
(null: the per-step chain over real processes is not built yet), perception.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from common.messages import RobotState
from common.tasks import get_task
from services.controller.rollout import ROBOT_DIM
from services.graph.attention import plan
from services.graph.config import GraphConfig
from services.graph.cost import GraphCost
from services.graph.node import GraphFrame, GraphLayout, ObjectNode
from services.graph.points import matched_points
from services.graph.state import full_state, point_features, robot_frame

T = 30
NAMES = ("block", "ring", "cup")
H, W, D = 240, 320, 4


def synthetic_demo(rng: np.random.Generator):
    n = 60
    stamps = np.arange(n) * 0.1
    tracks = np.tile([[-0.1, 0.05, 0.02], [0.1, -0.05, 0.01], [0.0, 0.2, 0.05]], (n, 1, 1))
    tracks[:, 0, :2] += np.clip((np.arange(n) - 20) / 20, 0, 1)[:, None] * [0.2, -0.1]
    tracks += 0.001 * rng.standard_normal(tracks.shape)
    grip = tracks[:, 0] + [-0.04, 0.0, 0.0]
    hand = np.stack([grip + [0, -0.02, 0], grip + [0, 0.02, 0], grip + [0, 0, 0.09]], axis=1)
    return stamps, tracks, hand


def images(rng: np.random.Generator, r0: int, c0: int):
    desc = rng.standard_normal((H, W, D)).astype(np.float32)
    mask = np.zeros((H, W), bool)
    mask[r0:r0 + 40, c0:c0 + 40] = True
    depth = np.full((H, W), 0.8)
    return desc, mask, depth


def one_episode(rng: np.random.Generator, cfg: GraphConfig, demo, views) -> float:
    """Seconds for attention + T graph steps + the cost's derivatives of one episode."""
    stamps, tracks, hand = demo
    K = np.array([[300.0, 0, W / 2], [0, 300.0, H / 2], [0, 0, 1]])
    t0 = time.perf_counter()
    p = plan(NAMES, tracks, hand, stamps, T, cfg)
    lay = GraphLayout(NAMES, p.anchor_order(), cfg.wrist_edge, ROBOT_DIM)
    cost = GraphCost(lay, p, get_task("pour").edge_weights, cfg)
    X = np.zeros((T, ROBOT_DIM + lay.dim))
    (dd, md, zd), (dr, mr, zr) = views
    for t in range(T):
        msg = RobotState(t=t, joint_positions=np.zeros(7), ee_position=p.objects[t, 0] + [-0.04, 0, 0.01],
                         ee_quaternion=np.array([1.0, 0.0, 0.0, 0.0]), gripper=0.04)
        objs = [ObjectNode(n, p.objects[t, j] + 0.01) for j, n in enumerate(NAMES)]
        robot = robot_frame(objs, msg)
        demo_objs = {n: ObjectNode(n, p.objects[t, j]) for j, n in enumerate(NAMES)}
        Pd, Pi = matched_points(dd, md, zd, K, None, dr, mr, zr, K, None, cfg.n_points, rng)
        a = lay.anchors[0]
        demo_f = GraphFrame("demo", demo_objs, points={a: Pd})
        robot_f = GraphFrame("robot", robot.objects, robot.hand, points={a: Pi})
        X[t] = full_state(np.zeros(ROBOT_DIM), robot_f, lay, point_features(demo_f, robot_f, lay))
    c = cost.eval(X, np.zeros((T, 4)))
    assert c.valid.all()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats (< 30 s)")
    ap.add_argument("--repeats", type=int, default=None, help="episodes timed (default 20, --quick 5)")
    args = ap.parse_args()
    reps = args.repeats or (5 if args.quick else 20)
    if reps < 1:
        ap.error("--repeats must be at least 1")
    rng = np.random.default_rng(0)
    cfg = GraphConfig()
    demo = synthetic_demo(rng)
    views = (images(rng, 100, 140), images(rng, 80, 160))
    one_episode(rng, cfg, demo, views)  # warm-up
    secs = [one_episode(rng, cfg, demo, views) for _ in range(reps)]
    step_ms = 1e3 * np.array(secs) / T
    print(f"graph step ({len(NAMES)} objects + hand + {cfg.n_points} points, T={T}, descriptors {W}x{H}x{D}): "
          f"median {np.median(step_ms):.2f} ms, max {step_ms.max():.2f} ms over {reps} episodes")
    print(json.dumps({
        "step_ms": round(float(np.median(step_ms)), 3),
        "step_ms_max": round(float(step_ms.max()), 3),
        "auroc": None,
        "clutter_delta": None,
        "wrong_delta": None,
        "chain_ms": None,
        "perception": None,
        "repeats": reps,
    }))


if __name__ == "__main__":
    main()
