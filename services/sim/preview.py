"""``python -m services.sim.preview``: render demonstrations (or robot resets) as contact sheets."""

from __future__ import annotations

import argparse
from pathlib import Path

from common.preview import contact_sheet


def _main() -> None:
    from common.tasks import TASKS
    from services.sim.config import SimConfig, SceneConfig, parse_overrides
    from services.sim.node import SimNode, run_demonstration

    ap = argparse.ArgumentParser(description="Render demonstrations (or robot resets) as contact sheets.")
    ap.add_argument("--task", action="append", choices=list(TASKS), help="task(s); default all")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rig", choices=("demo", "robot"), default="demo")
    ap.add_argument("--camera", default="front")
    ap.add_argument("--out", default="/tmp/veg_sim_preview")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("variation", nargs="*", help="SceneConfig overrides, key=value")
    args = ap.parse_args()
    variation = SceneConfig.from_dict(parse_overrides(args.variation))
    node = SimNode(SimConfig(width=args.width, height=args.height))
    for task in args.task or list(TASKS):
        frames = []
        if args.rig == "demo":
            for _ in run_demonstration(node, task, args.seed, variation):
                frames.append(node.render(args.camera).rgb)
        else:
            node.reset(task, args.seed, variation)
            frames.append(node.render(args.camera).rgb)
        out = contact_sheet(frames, Path(args.out) / f"{task}_{args.rig}_{args.camera}.png")
        print(f"{task}: {out} (success={node.success()})")
    node.close()


if __name__ == "__main__":
    _main()
