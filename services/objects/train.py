"""``veg train objects``: a per-scene detector from empty and object frames, with no labels.

    veg train objects --scene demo.mcap demo-empty.mcap --scene robot.mcap robot-empty.mcap \\
        --names block ring --out out/objects.pt
    veg train objects --sim stack --out out/stack.pt     # the simulator's demo + robot scenes, in-process
    veg train objects --for-demo demo.npz --robot-seed 3 --out out/run.pt   # a run's detector (veg imitate)

Each ``--scene OBJECTS EMPTY [BARE]`` is a pair (or triple) of frame sources: ``live`` or
``live:RIG`` (the next frame of ``veg camera`` on the bus, after Enter), an MCAP recording
(its first RGBDFrame of ``--camera``), a folder that ``veg camera --source folder`` reads (its
first pair), or a single colour image (``x_color.png`` with ``x_depth.png`` beside it). EMPTY
``plane:X0,Y0,X1,Y1`` stands for a missing empty picture: the table top is fitted as a plane in
the depth inside that image rectangle (``plane.py``; an approximation). The
optional BARE frame is the table without the hand or robot either; its difference to EMPTY
is the hand's or gripper's mask, pasted as an occluder. Scene 1 names the objects (``--names``
left to right, or obj0...); every later scene's proposals are matched to them by appearance.

``--for-demo D.npz`` trains the detector of a ``veg imitate`` run that has no ``--objects-model``
(:func:`train_for_demonstration`): the simulator's demonstration scene of the graph's task and
seed (``--demo-variation``) and the run's robot scene (``--robot-seed``, ``--robot-variation``),
the objects named by where the demonstration graph has them at its start; the last stdout line
is JSON ``{"out", "names", "steps", "seconds"}``.

The model file (``common.training``) holds the U-Net, its settings, the object names, the
training stats and, per object, the depth offset from its visible surface to its centre.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

from common import training
from common.config import add_dataclass_arguments, dataclass_from_args
from services.objects.config import TrainConfig
from services.objects.fitting import TrainingScene, train_and_save
from services.objects.frames import load_frame, sim_scenes

log = logging.getLogger("veg.objects.train")


# --------------------------------------------------------------------------- CLI


def _scene(specs: list[str], camera: str) -> TrainingScene:
    roi: tuple[int, ...] | None = None
    if specs[1].startswith("plane:"):
        try:
            roi = tuple(int(v) for v in specs[1][6:].split(","))
        except ValueError:
            roi = ()
        if len(roi) != 4 or roi[0] >= roi[2] or roi[1] >= roi[3]:
            raise ValueError(f"{specs[1]}: expected plane:X0,Y0,X1,Y1 with X0 < X1 and Y0 < Y1")
    frame = load_frame(specs[0], camera, "Put the objects in view, apart from each other")
    if specs[1].startswith("plane"):
        return TrainingScene(frame, None, None, roi)
    prompts = ["Take the objects away (the hand or robot stays)", "Take the hand or robot out of view too"]
    return TrainingScene(frame, *[load_frame(x, camera, why) for x, why in zip(specs[1:], prompts)])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="veg train objects", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n", 2)[2])
    parser.add_argument("--scene", nargs="+", action="append", metavar="FRAMES", default=[],
                        help="OBJECTS EMPTY [BARE]: frame sources of one scene (MCAP, camera folder or colour image)")
    parser.add_argument("--sim", metavar="TASK", default=None, help="render the simulator's demo and robot scenes of TASK instead")
    parser.add_argument("--sim-seed", type=int, default=0)
    parser.add_argument("--for-demo", metavar="D.npz|R.mcap", default=None,
                        help="train a run's detector: the demonstration scene of this demonstration graph (its task and seed) or "
                             "recording (its first frame, the objects named by the task's layout) and the robot scene --robot-seed, "
                             "objects named by where the graph has them at its start")
    parser.add_argument("--robot-seed", type=int, default=None, help="with --for-demo: the run's robot scene seed")
    parser.add_argument("--robot-variation", metavar="JSON", default=None, help="with --for-demo: the run's robot scene variation")
    parser.add_argument("--demo-variation", metavar="JSON", default=None, help="with --for-demo: the demonstration scene's variation")
    parser.add_argument("--camera", default="front")
    add_dataclass_arguments(parser, TrainConfig)
    args = parser.parse_args(argv)
    logging.basicConfig(level="INFO", format="%(levelname).1s %(name)s: %(message)s", stream=sys.stderr)
    try:
        cfg = dataclass_from_args(TrainConfig, args)
        training.choose_device(cfg.device)
        if sum(map(bool, (args.scene, args.sim, args.for_demo))) != 1:
            raise ValueError("give either --scene OBJECTS EMPTY [BARE] (one or more), --sim TASK or --for-demo D.npz")
        from services.objects.for_demo import for_demo_arguments

        for_demo = for_demo_arguments(args, cfg) if args.for_demo else None
        if not args.for_demo and (args.robot_seed, args.robot_variation, args.demo_variation) != (None, None, None):
            raise ValueError("--robot-seed, --robot-variation and --demo-variation go with --for-demo")
        if args.sim:
            from common.tasks import TASKS

            if args.sim not in TASKS:
                raise ValueError(f"--sim {args.sim!r}: expected one of {', '.join(TASKS)}")
        if cfg.detector == "maskrcnn":
            from services.objects.detector import MaskRCNNDetector

            try:
                MaskRCNNDetector([])
            except RuntimeError as e:
                raise ValueError(str(e)) from None
            raise ValueError("--detector maskrcnn: its fine-tuning loop is not written yet; this build trains --detector unet")
        for s in args.scene:
            if len(s) not in (2, 3):
                raise ValueError(f"--scene takes OBJECTS EMPTY [BARE], got {len(s)} sources: {' '.join(s)}")
        scenes = [] if for_demo else sim_scenes(args.sim, args.sim_seed, args.camera) if args.sim else [_scene(s, args.camera) for s in args.scene]
    except (ValueError, OSError) as e:
        parser.error(str(e))
    try:
        if isinstance(for_demo, dict):
            from services.objects.for_demo import train_for_recording

            path, stats, names = train_for_recording(args.for_demo, args.robot_seed, for_demo["robot_variation"], cfg, camera=args.camera)
        elif for_demo:
            from services.objects.for_demo import train_for_demonstration

            path, stats, names = train_for_demonstration(*for_demo, cfg, camera=args.camera)
        else:
            path, stats, names = train_and_save(scenes, cfg)
    except (ValueError, RuntimeError) as e:
        print(f"veg train objects: {e}", file=sys.stderr)
        return 1
    first, last = stats.first_last()
    print(f"{path}: objects {', '.join(names)}; {stats.steps} steps in {stats.seconds:.1f} s on {stats.device}, loss {first:.3f} -> {last:.3f}")
    if for_demo:  # for veg imitate, which reads the last line
        print(json.dumps({"out": str(path), "names": list(names), "steps": stats.steps, "seconds": stats.seconds}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
