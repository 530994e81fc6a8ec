"""Where the objects model sees the task's objects at a robot scene's reset: the perceived start
positions the demonstration is registered onto (``ImitationDemo.registered``).

The graph compares anchor-relative offsets in the table frame, and a robot scene does not lay its
objects out as the demonstration did, so before the cost the demonstration is turned about the
vertical onto the robot scene's start arrangement (``attention.register_plan``; README,
"Registration"). The oracle path takes that arrangement from the simulator's ground truth
(``services.controller.oracle.record_groundtruth``, a NAMED ORACLE). With learned perception it is what the objects
model sees in the robot scene's reset frame: :func:`perceived_start` resets the scene of the run
(the same task, scene seed and variation as its rollouts) in an in-process PyBullet world, renders
the run's camera once and runs the objects service's own node (``ObjectsNode``, the same model
file the run's objects services load) on that frame. Only perception at t = 0 is used: no goal,
no success check, no simulator pose.

``veg objects locate`` (:func:`main`) is the same in its own process, for ``veg imitate``, which
reaches the objects service through its commands only::

    veg objects locate --model out/push.pt --task push-straight --seed 0 --variation '{"clutter": 2}'

prints one JSON line ``{"start": {name: [x, y, z], ...}, "grip": [x, y, z]}`` (the robot's grip point at reset). A bad flag or a missing model file
exits 2 before any work; a model whose names are not the task's objects exits 1, saying so.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def perceived_start(objects_model: str, task: str, scene_seed: int, variation: dict | None = None,
                    camera: str = "front") -> tuple[dict[str, np.ndarray], np.ndarray]:
    """{object name: centroid (table frame)} that the objects model finds in the robot scene's reset
    frame (``scene_seed``, ``variation``: the run's), and the robot's grip point there (the gripper
    centre, from the arm's own state: proprioception, not perception). Objects it misses are absent.
    ValueError when the model's names are not the task's objects (say which)."""
    from services.objects.node import ObjectsNode
    from services.sim.api import SceneConfig, SimNode, frame_message

    node_o = ObjectsNode.from_file(objects_model, camera=camera)
    with SimNode() as sim:
        state = sim.reset(task, scene_seed, SceneConfig.from_dict(dict(variation or {})), rig="robot")
        objects = set(sim.scene.names)
        frame = frame_message(sim.render(camera), 0)
    unknown = [n for n in node_o.names if n not in objects]
    if unknown:
        raise ValueError(f"objects model {objects_model}: names {unknown} are not objects of task {task}'s robot scene "
                         f"({', '.join(sorted(objects))}); train it with --names of the demonstration's objects")
    seen = {o.name: np.asarray(o.centroid, float) for o in node_o.process(frame).objects if not o.stale}
    return seen, np.asarray(state.ee_position, float)


def parse_variation(flag: str, text: str) -> dict:
    """The JSON object of a ``--...-variation`` flag, checked as a scene variation (ValueError naming the flag)."""
    from services.sim.api import SceneConfig

    try:
        variation = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{flag}: not JSON ({e})") from None
    if not isinstance(variation, dict):
        raise ValueError(f"{flag}: expected a JSON object of scene settings, got {text}")
    try:
        SceneConfig.from_dict(variation)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{flag}: {e}") from None
    return variation


def main(argv: list[str] | None = None) -> int:
    """``veg objects locate ...``: :func:`perceived_start` as one JSON line."""
    from common.tasks import TASKS

    parser = argparse.ArgumentParser(prog="veg objects locate", description="Where the objects model sees the task's objects in "
                                     "a robot scene's reset frame (rendered in-process): one JSON line {\"start\": {name: [x, y, z]}}.")
    parser.add_argument("--model", required=True, help="objects model file (veg train objects)")
    parser.add_argument("--task", required=True, choices=list(TASKS))
    parser.add_argument("--seed", type=int, required=True, help="the robot scene's seed (the run's)")
    parser.add_argument("--variation", default="{}", help="the robot scene's variation as a JSON object (the run's)")
    parser.add_argument("--camera", default="front", choices=("front", "side", "wrist"), help="the camera the model sees")
    args = parser.parse_args(argv)
    try:
        if args.seed < 0:
            raise ValueError(f"--seed {args.seed}: must be >= 0")
        if not Path(args.model).is_file():
            raise ValueError(f"--model {args.model}: no such file")
        variation = parse_variation("--variation", args.variation)
    except ValueError as e:
        parser.error(str(e))
    try:
        start, grip = perceived_start(args.model, args.task, args.seed, variation, args.camera)
    except ValueError as e:  # the model's names are not the task's objects; a model file that cannot be used
        print(f"veg objects locate: {e}", file=sys.stderr)
        return 1
    print(json.dumps({"start": {n: [float(v) for v in xyz] for n, xyz in start.items()}, "grip": [float(v) for v in grip]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
