"""Simulator throughput: physics steps/s, rendered frames/s, wall time of an episode per task.

    python bench/sim.py [--quick] [--width 320 --height 240] [--substeps 96]

``--checks`` instead judges the demonstrator hand's own executions with the success checks
(services/sim/checks.py) over seeds 0-9 x every task x the variations the benches use, and
prints each check's figures (the worst over the runs): a check must accept them all.

Prints its figures, then exactly one JSON line with ``step_hz`` (physics sub-steps per
second, robot push-straight scene), ``render_hz`` (front camera frames per second) and
``episode_s`` (the MAX over tasks of one full robot episode with a front render after
reset and after every step); ``episode_s_mean`` and per-task times are included too, and
``render_ms_textured`` / ``render_ms_plain`` (the objects' printed textures on and off,
measured in interleaved rounds). Episodes run with the default scene: textured.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from common.tasks import TASKS
from services.sim.config import SimConfig
from services.sim.node import SimNode


def bench_physics(node: SimNode, seconds: float) -> float:
    node.reset("push-straight", 0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(100):
            node.bc.stepSimulation()
        n += 100
    return n / (time.perf_counter() - t0)


def bench_render(node: SimNode, seconds: float, camera: str = "front") -> float:
    node.reset("stack", 0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds or n < 3:
        node.render(camera)
        n += 1
    return n / (time.perf_counter() - t0)


def bench_textures(node: SimNode, rounds: int) -> dict[str, float]:
    """Median front-render ms of the pour and push scenes with textured and with plain objects,
    in interleaved rounds (SceneConfig.textures; the machine is shared and noisy)."""
    ms: dict[str, list[float]] = {"textured": [], "plain": []}
    for r in range(rounds):
        for name, on in (("textured", True), ("plain", False))[:: 1 if r % 2 == 0 else -1]:
            for task in ("pour", "push-straight"):
                node.reset(task, 0, {"textures": on})
                t = time.perf_counter()
                for _ in range(3):
                    node.render("front")
                ms[name].append((time.perf_counter() - t) / 3 * 1e3)
    return {k: float(np.median(v)) for k, v in ms.items()}


def bench_episode(node: SimNode, task: str, seed: int = 0, variation: dict | None = None) -> float:
    """One robot episode of ``task`` with small random actions, rendering every step."""
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    node.reset(task, seed, variation)
    node.render("front")
    s = TASKS[task]
    for _ in range(s.episode_length):
        a = rng.uniform(-1, 1, 4) * np.array([s.max_translation] * 3 + [s.max_rotation]) * 0.5
        if task.startswith("stack"):
            a[3] = 1.0
        node.step(a)
        node.render("front")
    return time.perf_counter() - t0


# Scene variations of the benches: the physical ones (clutter, the novel block and can, start
# yaw) and one that changes only the look (colours, lighting, the demo camera), which the checks,
# reading the physics, must judge the same.
CHECK_VARIATIONS: dict[str, dict] = {
    "default": {},
    "clutter": {"clutter": 3},
    "novel object": {"block": "square", "can": "tall_can"},
    "yaw jitter": {"yaw_jitter": 0.3},
    "look": {"table_color": [0.35, 0.45, 0.3, 1.0], "background_color": [0.6, 0.55, 0.5, 1.0],
             "lighting": {"direction": [-0.5, 0.4, 1.0], "ambient": 0.4},
             "demo_camera": {"eye": [0.4, 0.1, 0.4], "target": [0.0, 0.0, 0.02]}},
}
WORST = {"goal_miss_m": max, "max_path_distance_m": max, "max_lift_m": max, "ring_move_m": max, "release_height_m": max,
         "level_m": lambda v: max(v, key=abs), "tilt_deg": max, "offset_m": max, "poured": min, "mug_move_m": max,
         "mug_tilt_deg": max, "can_tilt_deg": min, "legs_pushed_from_behind": min}


def bench_checks(node: SimNode, seeds: range, variations: dict[str, dict]) -> dict[str, dict]:
    """The demonstrator's executions judged by the checks: per task, passes of runs, the clauses
    that failed where any did, and each figure's worst value over the runs."""
    out: dict[str, dict] = {}
    for task in TASKS:
        passed, runs, failed, figs = 0, 0, [], {}
        for name, var in variations.items():
            for seed in seeds:
                node.reset(task, seed, var, rig="demo")
                while not node.done:
                    node.demo_step()
                v = node.verdict()
                runs += 1
                passed += v.success
                failed += [f"{name} seed {seed}: {'; '.join(v.failed)}"] if not v.success else []
                for k, x in v.figures.items():
                    figs.setdefault(k, []).append(x)
        worst = {k: round(float(WORST[k](x)), 4) for k, x in figs.items() if k in WORST}
        out[task] = {"passed": passed, "runs": runs, "worst": worst, "failed": failed}
        print(f"checks {task:>22}: {passed}/{runs} demonstrations pass; worst {worst}", flush=True)
        for line in failed:
            print(f"    FAILED {line}")
    return out


def checks_main(args: argparse.Namespace) -> None:
    seeds = range(3) if args.quick else range(10)
    variations = dict(list(CHECK_VARIATIONS.items())[:2]) if args.quick else CHECK_VARIATIONS
    node = SimNode(SimConfig(substeps=args.substeps))
    t0 = time.perf_counter()
    try:
        result = bench_checks(node, seeds, variations)
    finally:
        node.close()
    passed, runs = sum(r["passed"] for r in result.values()), sum(r["runs"] for r in result.values())
    print(f"demonstrations passing their check: {passed}/{runs} ({len(seeds)} seeds x {len(variations)} variations x "
          f"{len(result)} tasks, {time.perf_counter() - t0:.0f} s)")
    print(json.dumps({"checks_passed": passed, "checks_runs": runs, "seeds": len(seeds), "variations": list(variations),
                      "by_task": {k: {"passed": r["passed"], "runs": r["runs"], "worst": r["worst"]} for k, r in result.items()},
                      "quick": args.quick}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="short measurements (under 30 s in all)")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--substeps", type=int, default=SimConfig.substeps)
    ap.add_argument("--renderer", default="tiny", choices=("tiny", "egl"))
    ap.add_argument("--checks", action="store_true", help="judge the demonstrator's executions with the success checks "
                    "(seeds 0-9 x tasks x variations; --quick: seeds 0-2, two variations) instead of timing")
    args = ap.parse_args()
    if args.checks:
        return checks_main(args)
    span = 1.0 if args.quick else 4.0
    node = SimNode(SimConfig(renderer=args.renderer, width=args.width, height=args.height, substeps=args.substeps))
    try:
        step_hz = bench_physics(node, span)
        print(f"physics: {step_hz:,.0f} sub-steps/s ({step_hz / args.substeps:,.1f} control steps/s at "
              f"{args.substeps} sub-steps per 0.4 s)")
        render_hz = bench_render(node, span)
        print(f"render: {render_hz:.1f} frames/s at {args.width}x{args.height} ({args.renderer}), "
              f"{1000 / render_hz:.0f} ms/frame")
        tex = bench_textures(node, 2 if args.quick else 6)
        print(f"textures: front render {tex['textured']:.1f} ms textured, {tex['plain']:.1f} ms plain "
              f"(ratio {tex['textured'] / tex['plain']:.2f}, interleaved)")
        episodes = {}
        for task in TASKS:
            reps = 1 if args.quick else 2
            episodes[task] = min(bench_episode(node, task, seed) for seed in range(reps))
            print(f"episode {task:>22}: {episodes[task]:.2f} s ({TASKS[task].episode_length} steps, "
                  f"render every step)")
    finally:
        node.close()
    worst = max(episodes.values())
    print(f"episode_s = max over tasks = {worst:.2f} s (mean {np.mean(list(episodes.values())):.2f} s)")
    print(json.dumps({"step_hz": round(step_hz, 1), "render_hz": round(render_hz, 2), "episode_s": round(worst, 3),
                      "episode_s_mean": round(float(np.mean(list(episodes.values()))), 3),
                      "episode_s_by_task": {k: round(v, 3) for k, v in episodes.items()},
                      "width": args.width, "height": args.height, "substeps": args.substeps,
                      "render_ms_textured": round(tex["textured"], 2), "render_ms_plain": round(tex["plain"], 2),
                      "renderer": args.renderer, "quick": args.quick}))


if __name__ == "__main__":
    main()
