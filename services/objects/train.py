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
import functools
import json
import logging
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from common import training
from common.config import add_dataclass_arguments, dataclass_from_args
from common.messages import RGBDFrame
from services.objects import proposals as pr
from services.objects.config import ProposalConfig, SynthConfig, TrainConfig, UNetSettings
from services.objects.detector import UNet, to_tensor, unet_loss
from services.objects.geometry import surface_offsets
from services.objects.synth import Generator, SceneSource, crop_of

log = logging.getLogger("veg.objects.train")


@dataclass
class TrainingScene:
    frame: RGBDFrame  # with the objects
    empty: RGBDFrame | None  # the empty workspace (hand or robot still there); None: fit the table plane
    bare: RGBDFrame | None = None  # the bare table, for the occluder crop
    plane_roi: tuple[int, int, int, int] | None = None  # empty None: where the table top shows


def _proposals(s: TrainingScene, i: int, cfg: ProposalConfig):
    """(proposals, empty-workspace colour image) of one scene."""
    if s.empty is None:
        from services.objects.plane import plane_foreground

        fg, background = plane_foreground(s.frame, s.plane_roi)
        return pr.components(s.frame, fg, cfg, i), background
    return pr.propose(s.frame, s.empty, cfg, i), s.empty.color.data


def scene_sources(scenes: list[TrainingScene], names: tuple[str, ...] = (), cfg: ProposalConfig = ProposalConfig()):
    """Proposals of every scene, named and matched; returns (sources, names, proposals per scene)."""
    if not scenes:
        raise ValueError("no training scenes")
    found = [_proposals(s, i, cfg) for i, s in enumerate(scenes)]
    first = pr.name_proposals(found[0][0], names)
    if not first:
        raise ValueError("scene 1: background subtraction found no object (are the two frames the same view, one without the objects?)")
    per_scene = [first] + [pr.match(first, props, cfg.max_match_distance) for props, _ in found[1:]]
    object_names = [p.name for p in first]
    sources = []
    for s, props, (_, background) in zip(scenes, per_scene, found):
        rgb = s.frame.color.data
        occ = []
        if s.bare is not None and s.empty is not None:
            occ = [crop_of(s.empty.color.data, o.mask) for o in pr.propose(s.empty, s.bare, cfg)[:1]]
        sources.append(SceneSource(background.copy(), {p.name: crop_of(rgb, p.mask) for p in props}, occ))
    return sources, object_names, per_scene


def fit(sources: list[SceneSource], names: list[str], cfg: TrainConfig, synth: SynthConfig = SynthConfig()):
    """Train a U-Net on synthetic images over ``sources``; returns (model, settings, stats)."""
    torch.manual_seed(cfg.seed)
    training.set_threads(cfg.threads)
    device = training.choose_device(cfg.device)
    gen = Generator(sources, names, synth, cfg.seed)
    settings = UNetSettings(n_objects=len(names), width=cfg.width, input_scale=cfg.input_scale, leak=cfg.leak)
    model = UNet(settings)

    def batch(_step: int):
        ss = [gen.sample() for _ in range(cfg.batch)]
        if cfg.crop:
            ss = [gen.crop(s, cfg.crop) for s in ss]
        x = to_tensor([s.rgb for s in ss], device)
        sem = torch.from_numpy(np.stack([s.semantic for s in ss])).to(device)
        am = torch.from_numpy(np.stack([s.amodal for s in ss])).to(device).float()
        return x, sem, am

    stats = training.train(model, functools.partial(unet_loss, object_weight=cfg.object_weight, dice=cfg.dice), batch, cfg.steps, lr=cfg.lr, device=device, progress=cfg.progress,
                           desc="objects", max_seconds=cfg.max_seconds)
    return model, settings, stats


def train_and_save(scenes: list[TrainingScene], cfg: TrainConfig, proposal: ProposalConfig | None = None,
                   synth: SynthConfig = SynthConfig()) -> tuple[Path, training.TrainStats, list[str]]:
    proposal = proposal or ProposalConfig(grabcut=cfg.grabcut)
    if cfg.detector != "unet":
        from services.objects.detector import MaskRCNNDetector

        MaskRCNNDetector([])  # a clear error without torchvision
        raise NotImplementedError("Mask R-CNN fine-tuning is wired for GPU hosts only; this build trains --detector unet")
    t0 = time.perf_counter()
    sources, names, per_scene = scene_sources(scenes, cfg.names, proposal)
    log.info("objects: %s; %d scenes (%s proposals)", ", ".join(names), len(scenes), [len(p) for p in per_scene])
    # (a scene without an empty picture has no table frame to measure the offset in: it counts 0)
    offsets = surface_offsets([(s.frame, props) for s, props in zip(scenes, per_scene) if s.empty is not None], names)
    model, settings, stats = fit(sources, names, cfg, synth)
    meta = {"names": names, "depth_offset_m": offsets, "image_size": [scenes[0].frame.color.width, scenes[0].frame.color.height],
            "proposal_seconds": time.perf_counter() - t0 - stats.seconds, "train_config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()}}
    path = training.save_model(cfg.out, model, settings, stats, meta)
    return path, stats, names


# --------------------------------------------------------------------------- frame sources


def live_frame(rig: str, camera: str, prompt: str = "", timeout: float = 30.0) -> RGBDFrame:
    """The next frame on ``veg/<rig>/camera/<camera>/rgbd`` (after Enter, when a person is at the terminal)."""
    import threading

    from common import keys
    from common.bus import Bus, BusConfig

    if prompt and sys.stdin.isatty():
        input(f"{prompt}; press Enter to take the picture ")
    got: list[RGBDFrame] = []
    done = threading.Event()
    with Bus(BusConfig.from_env()) as bus:
        bus.subscribe(keys.camera_rgbd(rig, camera), RGBDFrame, lambda f: (got.append(f), done.set()), mode="latest")
        if not done.wait(timeout):
            raise ValueError(f"no frame on {keys.camera_rgbd(rig, camera)} within {timeout:.0f} s (is `veg camera` running?)")
    return got[0]


def load_frame(spec: str, camera: str = "front", prompt: str = "") -> RGBDFrame:
    """One RGBDFrame: ``live[:RIG]`` (the bus), an MCAP file, a camera folder or a colour image with its depth beside it."""
    from common.frame_sources import FolderSource, RecordingSource, SourceError

    if spec == "live" or spec.startswith("live:"):
        return live_frame(spec.partition(":")[2] or "robot", camera, prompt)
    p = Path(spec)
    try:
        if p.suffix == ".mcap":
            src = RecordingSource(p, camera)
            src.paced = False
            from common.recording.reader import read
            from common.messages import decode

            for r in read(p):
                if src._mine(r.key, r.schema):
                    return decode(r.payload, RGBDFrame, key=r.key)
            raise SourceError(f"{p}: no frame of camera {camera!r}")
        if p.is_dir():
            return next(iter(FolderSource(p, camera).frames()))
        if p.is_file():
            return next(iter(_single(p, camera).frames()))
    except SourceError as e:
        raise ValueError(str(e)) from None
    raise ValueError(f"{spec}: no such recording, folder or image")


def _single(color: Path, camera: str):
    from common.frame_sources import FolderSource

    src = FolderSource(color.parent, camera)
    src.pairs = [pair for pair in src.pairs if pair[0] == color] or src.pairs[:0]
    if not src.pairs:
        raise ValueError(f"{color}: not a colour image of its folder's colour/depth pairs")
    return src


def sim_scenes(task: str, seed: int = 0, camera: str = "front") -> list[TrainingScene]:
    """The simulator's demonstration and robot scenes of ``task`` (seed ``seed``), rendered in-process."""
    return _rig_scenes(task, [("demo", seed, None), ("robot", seed, None)], camera)


def _rig_scenes(task: str, rigs: list[tuple[str, int, dict | None]], camera: str) -> list[TrainingScene]:
    """A training scene (objects, empty workspace, bare table) per (rig, seed, variation), rendered in-process."""
    from services.objects.simscenes import training_pair
    from services.sim.api import SimNode

    out = []
    with SimNode() as node:
        for rig, seed, variation in rigs:
            full, empty, bare, _truth = training_pair(node, task, seed, rig, variation, camera=camera)
            out.append(TrainingScene(full, empty, bare))
    return out


def names_by_position(props: list, frame: RGBDFrame, named: dict[str, np.ndarray], max_distance: float = 0.05) -> tuple[str, ...]:
    """The names of ``named`` (a table-frame position per object in this scene: a demonstration
    graph's first step) in the order ``--names`` takes them (left to right by image column), by
    matching each proposal's centroid to the nearest named position (Hungarian, on xy). ValueError
    when the counts differ or a match is farther than ``max_distance`` (m), naming the objects."""
    from scipy.optimize import linear_sum_assignment

    from services.objects.geometry import centroid

    order = pr.left_to_right(props)
    names = list(named)
    if len(order) != len(names):
        raise ValueError(f"background subtraction found {len(order)} objects where the demonstration has {len(names)} "
                         f"({', '.join(names)}); name them yourself: veg train objects --names ...")
    c = frame.calibration
    found = []
    for p in order:
        xyz = centroid(p.mask, frame.depth_m(), c.K, c.pose)
        found.append(np.full(3, np.inf) if xyz is None else xyz)
    cost = np.array([[np.linalg.norm(f[:2] - np.asarray(named[n], float)[:2]) for n in names] for f in found])
    rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e6))
    far = [f"{names[j]} ({cost[i, j] * 100:.1f} cm)" for i, j in zip(rows, cols) if cost[i, j] > max_distance]
    if far:
        raise ValueError(f"no object found where the demonstration has {', '.join(far)}; name them yourself: veg train objects --names ...")
    return tuple(names[j] for _, j in sorted(zip(rows, cols)))


def train_for_demonstration(task: str, demo_seed: int, demo_variation: dict | None, demo_start: dict[str, np.ndarray],
                            robot_seed: int, robot_variation: dict | None, cfg: TrainConfig, camera: str = "front"
                            ) -> tuple[Path, training.TrainStats, list[str]]:
    """The per-scene detector of a run (``veg imitate`` without ``--objects-model``): trained on the
    simulator's demonstration scene and the run's robot scene (each with its empty workspace, as
    ``veg train objects --sim``), the objects named by where the demonstration graph has them at
    its start (``names_by_position``) instead of by hand."""
    scenes = _rig_scenes(task, [("demo", demo_seed, demo_variation), ("robot", robot_seed, robot_variation)], camera)
    proposal = ProposalConfig(grabcut=cfg.grabcut)
    names = names_by_position(pr.propose(scenes[0].frame, scenes[0].empty, proposal, 0), scenes[0].frame, demo_start)
    return train_and_save(scenes, replace(cfg, names=names), proposal)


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
    parser.add_argument("--for-demo", metavar="D.npz", default=None,
                        help="train a run's detector: the demonstration scene of this demonstration graph (its task and seed) and "
                             "the robot scene --robot-seed, objects named by where the graph has them at its start")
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
        for_demo = _for_demo_arguments(args, cfg) if args.for_demo else None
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
        if for_demo:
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


def _for_demo_arguments(args, cfg: TrainConfig) -> tuple:
    """(task, demo seed, demo variation, demo start, robot seed, robot variation) of ``--for-demo``; ValueError / OSError
    naming the flag."""
    from common.graph.demo import ImitationDemo
    from services.objects.locate import parse_variation

    if args.robot_seed is None or args.robot_seed < 0:
        raise ValueError("--for-demo needs --robot-seed S (the run's robot scene, S >= 0)")
    if cfg.names:
        raise ValueError("--for-demo names the objects by where the demonstration has them; leave --names out")
    demo_variation = parse_variation("--demo-variation", args.demo_variation or "{}")
    robot_variation = parse_variation("--robot-variation", args.robot_variation or "{}")
    demo = ImitationDemo.load(args.for_demo)
    start = {n: demo.plan.objects[0, i] for i, n in enumerate(demo.plan.names)}
    return demo.task, demo.seed, demo_variation or None, start, args.robot_seed, robot_variation or None


if __name__ == "__main__":
    sys.exit(main())
