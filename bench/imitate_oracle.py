"""Imitation from the graph cost with GROUND-TRUTH perception (a NAMED ORACLE), in one process.

Per scene seed: one simulated hand demonstration (demo scene ``--demo-seed``), its graph
sequence from the simulator's ground truth, then PILQR on the robot in the simulator with
state = robot features + graph state and cost = the graph cost (services/controller/oracle.py, the loop of
services/controller/imitation.py).
Judged by the simulator's success check on one noise-free execution of the kept policy's mean;
the share of the final noisy rollouts that succeed beside it.

Prints per seed: iterations to the first success of the mean execution, the kept iteration,
final block error, noisy successes, wall time and seconds per stage; ends with one JSON line.
``--quick``: one seed, 1 iteration of 2 rollouts (a smoke run, ~30 s; it is not expected to
succeed). Timings are of a loaded, shared 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from dataclasses import asdict, replace

from common.config import add_dataclass_arguments, dataclass_from_args
from common.graph.config import GraphConfig
from services.controller.config import ImitationSettings
from services.controller.oracle import PERCEPTION, PUSH_MOTION_THRESHOLD, OracleRun, run


def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed {text!r}: expected comma-separated integers, e.g. 0,1,2") from None
    if not seeds or any(s < 0 for s in seeds):
        raise argparse.ArgumentTypeError(f"--seed {text!r}: at least one non-negative integer")
    return seeds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="push-straight")
    ap.add_argument("--seed", type=_seeds, default=[0, 1, 2], help="robot scene seeds, comma-separated")
    ap.add_argument("--demo-seed", type=int, default=7)
    ap.add_argument("--no-align", dest="align", action="store_false",
                    help="ablation: the demonstration's offsets in the table frame as recorded (not registered "
                         "to the robot scene's start arrangement)")
    ap.add_argument("--demo-same-scene", action="store_true",
                    help="diagnostic: each seed's demonstration in the robot's own scene (demo seed = seed)")
    ap.add_argument("--demo-nominal", action="store_true",
                    help="the demonstration in the nominal scene (no start perturbation; --demo-seed then moot)")
    ap.add_argument("--no-hand", action="store_true", help="ablation: hand edges weigh 0")
    ap.add_argument("--gripper", default="clone", choices=("clone", "open", "closed", "task"))
    ap.add_argument("--wrist-edge", action="store_true",
                    help="ablation: add the demonstrator's wrist <-> gripper centre edge (off by default here)")
    ap.add_argument("--centre-match", default="", choices=("", "wrist", "pinch"),
                    help="with a centre edge: the gripper centre <-> the wrist or <-> the pinch (thumb-index "
                         "midpoint); naming it turns the centre edge on")
    ap.add_argument("--no-wrist-edge", action="store_true", help=argparse.SUPPRESS)  # the default; kept for old commands
    ap.add_argument("--out", default="", help="folder for per-seed outputs (summary.json, cost.png)")
    ap.add_argument("--quick", action="store_true", help="1 seed, 1 iteration of 2 rollouts (~30 s)")
    add_dataclass_arguments(ap, ImitationSettings)  # the loop's settings, as veg imitate takes them
    args = ap.parse_args(argv)
    try:
        cfgs = []
        seeds = args.seed[:1] if args.quick else args.seed
        for seed in seeds:
            loop = dataclass_from_args(ImitationSettings, args, base=ImitationSettings.for_task(args.task))
            if args.quick:
                loop = replace(loop, iterations=1, rollouts=2)
            cfgs.append(OracleRun(
                task=args.task, seed=seed, demo_seed=seed if args.demo_same_scene else args.demo_seed, demo_nominal=args.demo_nominal,
                hand=not args.no_hand, gripper=args.gripper, align=args.align, loop=loop,
                graph=GraphConfig(motion_threshold=PUSH_MOTION_THRESHOLD, wrist_edge=bool(args.centre_match) or (args.wrist_edge and not args.no_wrist_edge),
                                  centre_match=args.centre_match or "wrist")))
    except ValueError as e:
        ap.error(str(e))
    t0 = time.perf_counter()
    rows = []
    for cfg in cfgs:
        demo = "nominal scene" if cfg.demo_nominal else f"demo seed {cfg.demo_seed}"
        print(f"{cfg.task} seed {cfg.seed} ({demo}), perception={PERCEPTION} (named oracle), "
              f"hand edges {'on' if cfg.hand else 'off'}, gripper {cfg.gripper}, keep best {cfg.loop.keep_best}")
        out = f"{args.out}/seed{cfg.seed}" if args.out else None
        s = run(cfg, out)
        rows.append(s)
        err = s.get("block_error_m")  # None: the task has no goal point (stacking is judged on the ring)
        err_text = "n/a" if err is None else f"{100 * err:.1f} cm"
        print(f"  => success={s['success']}  first success at iteration {s['first_success_iteration']}  kept "
              f"iteration {s['kept_iteration']}  block error {err_text}  objects vs demonstration "
              f"{100 * s['final_object_error_m']:.1f} cm  noisy successes "
              f"{s['noisy_success_share']:.2f}  final cost {s['final_cost']:.3f}  gripper {s['gripper']}  "
              f"wall {s['wall_s']:.0f} s  stages {s['stage_s']}")
    result = {
        "task": args.task, "perception": PERCEPTION, "quick": args.quick, "demo_seed": args.demo_seed,
        "demo_nominal": args.demo_nominal, "demo_same_scene": args.demo_same_scene,
        "hand_edges": not args.no_hand, "align": args.align, "settings": asdict(cfgs[0].loop),
        "wrist_edge": bool(args.centre_match) or (args.wrist_edge and not args.no_wrist_edge), "centre_match": args.centre_match or "wrist",
        "seeds": [r["seed"] for r in rows], "success": [r["success"] for r in rows],
        "successes": sum(r["success"] for r in rows),
        "first_success_iteration": [r["first_success_iteration"] for r in rows],
        "kept_iteration": [r["kept_iteration"] for r in rows],
        "block_error_cm": [None if r.get("block_error_m") is None else round(100 * r["block_error_m"], 2) for r in rows],
        "block_offset_cm": [None if r.get("block_offset_m") is None else [round(100 * v, 2) for v in r["block_offset_m"]] for r in rows],
        "final_object_error_cm": [round(100 * r["final_object_error_m"], 2) for r in rows],
        "noisy_success_share": [r["noisy_success_share"] for r in rows],
        "final_cost": [round(r["final_cost"], 4) for r in rows],
        "wall_s": [round(r["wall_s"], 1) for r in rows], "total_s": round(time.perf_counter() - t0, 1),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
