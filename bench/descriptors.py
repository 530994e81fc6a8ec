"""Dense descriptors: how well they match, how fast they run, how long they train.

    PYTHONPATH=. python bench/descriptors.py            # textured and plain objects, 300 s of training each
    PYTHONPATH=. python bench/descriptors.py --quick    # within 30 s (tiny training: figures near chance)

Per surface condition (textured objects, then the plain primitives, ``SceneConfig.textures``):

1. ``veg collect views`` of the robot's workspace, one scene per task (push-straight:
   octagon + ring; pour: can + mug), ``--views`` wrist frames each, to MCAP;
2. ``veg train descriptors`` on them for ``--seconds`` (``TrainConfig``'s defaults);
3. held-out wrist views of the same scenes on other random trajectories (other seeds):
   **within** an instance, pairs of held-out views, every task object;
4. **across instances**: the octagon's points found on the square, the can's on the tall can
   (neither seen in training), same scene seed (same placement), other viewpoints;
5. **demonstration <-> robot**: the demonstrator's workspace (another seed: other object
   poses, the hand in view, its front camera) against the robot's front camera, per object;
6. inference ms per 320x240 frame (median of 10; wall and the process's CPU time), beside the
   former default net (16x4 U-Net at full resolution) timed in the same loop, and training
   seconds.

Ground-truth correspondences come from simulator poses and segmentation (evaluation only;
``services.descriptors.evaluate``). Every PCK is printed beside its chance level, a random
pixel in the right object's mask; within an instance also beside the **shape-only ceiling**
(``evaluate.shape_descriptors``: a perfect descriptor of each object's shape folded by its
rotational symmetry). With textures on, all four objects carry print (blocks' glyphs, the can's
label, the ring's numbered sectors, the mug's decal), so a descriptor that reads print is not
bound by it: there it is the **shape-only (print-blind) reference**, what knowing only the shape
would score, and a figure above it shows print being read; plain, it is the ceiling. Within an
instance and demonstration -> robot are also scored **made rigidly consistent** (``*_rigid``:
the best matches' consensus rigid motion moves every query point, ``evaluate.rigid_pixels``, what
the graph's point nodes use; ``--rigid-threshold``). The machine is shared: training seconds buy fewer steps
under load, so the fixed-time figures here are pessimistic. Last line: JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common import training  # noqa: E402
from common.matching import RIGID_THRESHOLD  # noqa: E402
from services.descriptors.collect import CollectConfig, camera_pose, collect, move_wrist_camera, viewpoint  # noqa: E402
from services.descriptors.config import LOSSES, TrainConfig  # noqa: E402
from services.descriptors.evaluate import EvalFrame, Scores, draw_matches, instance_scale, score_pair, shape_descriptors, training_fit  # noqa: E402
from services.descriptors.net import PRETRAINED, DescriptorNet, NetConfig, describe  # noqa: E402
from services.descriptors.train import fit, load_scenes  # noqa: E402

TASKS = {"push-straight": ("yellow_octagon", "purple_ring"), "pour": ("can", "mug")}
PRINTED = ("yellow_octagon", "purple_ring", "can", "mug")  # the objects that carry print with textures on (all four since the ring and mug got theirs)
TRAIN_FLAGS = ("matches", "nonmatches", "flip_p", "background_p", "crop", "dim", "base", "levels", "stride", "pairs", "lr", "loss", "temperature",
               "trunk", "frozen", "canonical", "trunk_lr")
CROSS = {"push-straight": ({"block": "square"}, "yellow_octagon", "orange_square"), "pour": ({"can": "tall_can"}, "can", "tall_can")}


def torch_threads() -> int:
    import torch

    return torch.get_num_threads()


def held_out_views(node, task: str, variation: dict, n: int, seed: int, objs: tuple[str, ...]) -> list[EvalFrame]:
    from services.descriptors.collect import aim_point

    cfg = CollectConfig(task=task)
    rng = np.random.default_rng(seed)
    node.reset(task, 0, variation, rig="robot")
    out = []
    while len(out) < n:
        aim = aim_point(task) + np.r_[rng.uniform(-0.08, 0.08, 2), 0.0]
        move_wrist_camera(node, camera_pose(viewpoint(rng, cfg), aim))
        f = EvalFrame.render(node, "wrist")
        if all((f.segmentation == f.bodies[o]).sum() >= 30 for o in objs):
            out.append(f)
    return out


TRACK = {"pour": ("can", "mug"), "push-straight": ("yellow_octagon",)}  # what --track follows through held-out demonstrations


def track_figures(model, variation: dict, args) -> dict:
    """Points on the can, the mug and the block followed through held-out demonstrations (the front
    camera, the simulated hand pouring and pushing at seeds 2001..), 3D error against ground truth."""
    from services.descriptors.evaluate import track_errors
    from services.sim.api import run_demonstration
    from services.sim.node import SimNode

    per: dict[str, list[np.ndarray]] = {}
    tilts = []
    with SimNode() as node:
        for task, objs in TRACK.items():
            for seed in range(2001, 2001 + args.track_demos):
                frames = []
                for _ in run_demonstration(node, task, seed, variation):
                    f = EvalFrame.render(node, "front")
                    f.desc = describe(model, f.rgb, K=f.K, T=f.T)
                    frames.append(f)
                for o in objs:
                    err, tilt = track_errors(frames, o, np.random.default_rng(seed), threshold=args.rigid_threshold)
                    per.setdefault(o, []).append(err)
                    if o == "can":
                        tilts.append(tilt)
    out: dict = {"track_can_tilt_rad": round(float(max(tilts)), 3) if tilts else None, "track_by_object": {}}
    for o, errs in per.items():
        e = np.concatenate([x.ravel() for x in errs])
        e = e[np.isfinite(e)]
        frame_med = np.concatenate([np.nanmedian(x, axis=1)[np.isfinite(x).any(1)] for x in errs])
        out["track_by_object"][o] = {"err_cm_median": round(float(np.median(e)) * 100, 2), "err_cm_p90": round(float(np.percentile(e, 90)) * 100, 2),
                                     "frames_within_2cm": round(float(np.mean(frame_med <= 0.02)), 3), "frames": int(len(frame_med))}
    can = out["track_by_object"].get("can", {})
    out["track_err_cm"] = can.get("err_cm_median")
    out["track_err_cm_p90"] = can.get("err_cm_p90")
    out["track_within_2cm"] = can.get("frames_within_2cm")
    print(f"tracking through held-out demonstrations (can tilts up to {out['track_can_tilt_rad']} rad): "
          + "; ".join(f"{o} median {v['err_cm_median']} cm, p90 {v['err_cm_p90']} cm, {v['frames_within_2cm']:.0%} of frames within 2 cm"
                      for o, v in out["track_by_object"].items()), flush=True)
    return out


def run_condition(textures: bool, args, work: Path) -> dict:
    from services.sim.node import SimNode

    variation = {"textures": textures}
    tag = "textured" if textures else "plain"
    t0 = time.perf_counter()
    files = []
    for task in TASKS:
        path = work / f"views-{tag}-{task}.mcap"
        # scene seed 0: the scene the held-out views below look at (their trajectories use other seeds)
        collect(CollectConfig(task=task, views=args.views, seed=0), variation, path)
        files.append(path)
    scenes = [s for f in files for s in load_scenes(f)[0]]
    collect_s = time.perf_counter() - t0
    cfg = TrainConfig(seconds=args.seconds, steps=args.steps, seed=args.seed, threads=args.threads,
                      **{k: getattr(args, k) for k in TRAIN_FLAGS if getattr(args, k) is not None})
    if args.model:  # evaluate a saved model (``--save-model``'s file): no training here
        training.set_threads(args.threads)
        loaded = training.load_model(args.model.replace("{tag}", tag), expect=DescriptorNet)
        model, stats = loaded.model, loaded.stats
        if stats is None:
            raise SystemExit(f"{args.model}: the model file holds no training stats")
    elif args.no_head:  # the pretrained trunk's own features, nothing trained (the frozen-feature probe)
        training.set_threads(args.threads)
        trunk = cfg.trunk if cfg.trunk in PRETRAINED else "lite0"
        model = DescriptorNet(NetConfig(dim=PRETRAINED[trunk], trunk=trunk, head=False, canonical=cfg.canonical)).eval()
        stats = training.TrainStats(device="cpu")
    else:
        model, stats = fit(scenes, cfg, progress=not args.quiet)  # sets torch's threads
    first, last = stats.first_last()
    print(f"[{tag}] collected {sum(len(s) for s in scenes)} views in {collect_s:.1f} s; trained {stats.steps} steps in "
          f"{stats.seconds:.1f} s, loss {first:.3f} -> {last:.3f}", flush=True)

    if args.save_model:
        training.save_model(Path(args.save_model.replace("{tag}", tag)), model, model.cfg, stats, {"bench": tag})
    rng = np.random.default_rng(args.seed + 7)
    within, cross, demo = Scores(), Scores(), Scores()
    pictures, rigid_pictures = [], []
    by_angle: dict[str, Scores] = {}
    per: dict[str, Scores] = {}
    with SimNode() as node:
        for task, objs in TASKS.items():
            views = held_out_views(node, task, variation, args.held_out, 1000 + args.seed, objs)
            for f in views:
                f.desc = describe(model, f.rgb, K=f.K, T=f.T)
                f.shape = shape_descriptors(f, objs)  # the shape-only ceiling (evaluation only)
            for i in range(len(views)):
                j = (i + 1 + int(rng.integers(len(views) - 1))) % len(views)
                za, zb = views[i].T[:3, 2], views[j].T[:3, 2]
                angle = float(np.degrees(np.arccos(np.clip(za @ zb, -1, 1))))
                band = "<30" if angle < 30 else "30-60" if angle < 60 else ">=60"
                for o in objs:
                    s = score_pair(views[i], views[j], o, o, rng, args.points, rigid_threshold=args.rigid_threshold)
                    within.add(s)
                    per.setdefault(o, Scores()).add(s)
                    by_angle.setdefault(band, Scores()).add(s)
            sub, oa, ob = CROSS[task]
            others = held_out_views(node, task, {**variation, **sub}, args.held_out, 2000 + args.seed, (ob,))
            for f in others:
                f.desc = describe(model, f.rgb, K=f.K, T=f.T)
            for i in range(len(views)):
                j = (i + 1) % len(others)
                s = score_pair(views[i], others[j], oa, ob, rng, args.points, scale=instance_scale(oa, ob))
                cross.add(s)
                per.setdefault(f"{oa}->{ob}", Scores()).add(s)
            node.reset(task, 0, variation, rig="robot")
            robot = EvalFrame.render(node, "front")
            robot.desc = describe(model, robot.rgb, K=robot.K, T=robot.T)
            for seed in range(1, 1 + args.demo_scenes):
                node.reset(task, seed, variation, rig="demo")
                dem = EvalFrame.render(node, "front")
                dem.desc = describe(model, dem.rgb, K=dem.K, T=dem.T)
                for o in objs:
                    s = score_pair(dem, robot, o, o, rng, args.points, rigid_threshold=args.rigid_threshold)
                    demo.add(s)
                    per.setdefault(f"demo:{o}", Scores()).add(s)
                if seed == 1 and args.png:
                    pictures.append(draw_matches(dem, robot, list(objs), np.random.default_rng(0), scale=2))
                    rigid_pictures.append(draw_matches(dem, robot, list(objs), np.random.default_rng(0), scale=2, rigid=True))
        img = robot.rgb
        from services.sim.camera import Frame
        from services.sim.service import frame_message

        robot_msgs = [frame_message(Frame("front", robot.rgb, robot.depth, robot.K, robot.T), 0)]
    if args.png and pictures:
        import cv2

        png = Path(args.png.replace("{tag}", tag))
        for path, pics in ((png, pictures), (png.with_name(f"{png.stem}-rigid{png.suffix}"), rigid_pictures)):
            cv2.imwrite(str(path), cv2.cvtColor(np.concatenate(pics, axis=0), cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
            print(f"[{tag}] wrote {path}")
    # inference time per 320x240 frame, wall and CPU (the process's own CPU time: less sensitive to the
    # other loads of a shared machine), interleaved with the former default net (16x4 U-Net at full
    # resolution, D 3; its weights do not change its time) so that the ratio is side by side
    reference = DescriptorNet(NetConfig()).eval()
    times, cpu, ref_times, ref_cpu = [], [], [], []
    for k in range(args.infer_reps + 1):
        for m, wall_list, cpu_list in ((model, times, cpu), (reference, ref_times, ref_cpu)):
            t, c = time.perf_counter(), time.process_time()
            describe(m, img, K=robot.K, T=robot.T)
            if k:
                wall_list.append((time.perf_counter() - t) * 1e3)
                cpu_list.append((time.process_time() - c) * 1e3)
    infer_ms, infer_cpu_ms = float(np.median(times)), float(np.median(cpu))
    ref_ms, ref_cpu_ms = float(np.median(ref_times)), float(np.median(ref_cpu))
    from services.descriptors.node import DescriptorsNode

    cropper = DescriptorsNode(model, crop_margin=16)
    box = cropper.crop_box(robot_msgs[0])
    times = []
    for _ in range(args.infer_reps + 1):
        t = time.perf_counter()
        cropper.process(robot_msgs[0])
        times.append((time.perf_counter() - t) * 1e3)
    infer_ms_crop = float(np.median(times[1:]))
    crop_frac = 1.0 if box is None else (box[2] - box[0]) * (box[3] - box[1]) / img.shape[0] / img.shape[1]

    track = track_figures(model, variation, args) if args.track else {}

    # the fit on its own training views, by distance along a collected trajectory (underfitting shows here)
    fit_gaps = (1, 3, 9)
    fitted = {g: Scores() for g in fit_gaps}
    for scene in scenes:
        for g, sc in training_fit(model, scene, fit_gaps, rng, pairs=2 if args.quick else 6, n=args.points).items():
            fitted[g].add(sc)
    w, c, d = within.summary(), cross.summary(), demo.summary()
    print(f"[{tag}] within an instance ({w['n']} points): median {w['median_px']:.1f} px, "
          f"PCK@5 {w['pck5']:.3f} (chance {w['pck5_chance']:.3f}, shape-only ceiling {w['pck5_shape']:.3f}), "
          f"PCK@10 {w['pck10']:.3f} (chance {w['pck10_chance']:.3f}, shape-only ceiling {w['pck10_shape']:.3f}); "
          f"made rigidly consistent: PCK@5 {w['pck5_rigid']:.3f}, PCK@10 {w['pck10_rigid']:.3f}")
    for name, s in per.items():
        x = s.summary()
        ceiling = f", shape {x['pck5_shape']:.3f} / {x['pck10_shape']:.3f}" if s.shape_errors else ""
        print(f"[{tag}]   {name:>30}: n {x['n']:4d}  median {x['median_px']:5.1f} px  PCK@5 {x['pck5']:.3f} ({x['pck5_chance']:.3f})  "
              f"PCK@10 {x['pck10']:.3f} ({x['pck10_chance']:.3f}){ceiling}; rigid PCK@10 {x['pck10_rigid']:.3f}")
    surface = {}
    plain = tuple(o for objs in TASKS.values() for o in objs if not (textures and o in PRINTED))
    for kind, names in (("printed", PRINTED if textures else ()), ("plain", plain)):
        if names:
            agg = Scores()
            for o in names:
                agg.add(per[o])
            surface[kind] = x = agg.summary()
            print(f"[{tag}]   within, {kind} objects ({', '.join(names)}): n {x['n']:4d}  PCK@5 {x['pck5']:.3f} ({x['pck5_chance']:.3f}, "
                  f"shape {x['pck5_shape']:.3f})  PCK@10 {x['pck10']:.3f} ({x['pck10_chance']:.3f}, shape {x['pck10_shape']:.3f})")
    surfaces = {}
    for printed, label in ((True, "on print"), (False, "off print (cans' and mug's rims, insides, handle)")):
        x = within.where(printed).summary()
        surfaces["on_print" if printed else "off_print"] = x
        if x["n"]:
            print(f"[{tag}]   within, query points {label}: n {x['n']:4d}  PCK@5 {x['pck5']:.3f} ({x['pck5_chance']:.3f}, shape "
                  f"{x['pck5_shape']:.3f})  PCK@10 {x['pck10']:.3f} ({x['pck10_chance']:.3f}, shape {x['pck10_shape']:.3f})")
    for band in ("<30", "30-60", ">=60"):
        if band in by_angle:
            x = by_angle[band].summary()
            print(f"[{tag}]   within, views {band:>5} deg apart: n {x['n']:4d}  median {x['median_px']:5.1f} px  PCK@5 {x['pck5']:.3f} "
                  f"({x['pck5_chance']:.3f})  PCK@10 {x['pck10']:.3f} ({x['pck10_chance']:.3f})")
    for g, sc in fitted.items():
        x = sc.summary()
        print(f"[{tag}]   training views {g} frame(s) apart on a trajectory (depth-and-pose truth): n {x['n']:4d}  "
              f"median {x['median_px']:5.1f} px  PCK@5 {x['pck5']:.3f}  PCK@10 {x['pck10']:.3f}")
    print(f"[{tag}] across instances ({c['n']} points): PCK@5 {c['pck5']:.3f} (chance {c['pck5_chance']:.3f}), "
          f"PCK@10 {c['pck10']:.3f} (chance {c['pck10_chance']:.3f})")
    print(f"[{tag}] demonstration -> robot ({d['n']} points): median {d['median_px']:.1f} px, PCK@5 {d['pck5']:.3f} "
          f"(chance {d['pck5_chance']:.3f}), PCK@10 {d['pck10']:.3f} (chance {d['pck10_chance']:.3f}); "
          f"made rigidly consistent: PCK@5 {d['pck5_rigid']:.3f}, PCK@10 {d['pck10_rigid']:.3f}")
    print(f"[{tag}] net {model.cfg}: {model.parameters_count() / 1e6:.2f} M parameters")
    print(f"[{tag}] inference {infer_ms:.1f} ms per 320x240 frame, {infer_cpu_ms:.1f} ms of CPU ({torch_threads()} torch thread(s)); "
          f"the former default (16x4 U-Net at full resolution) beside it: {ref_ms:.1f} ms, {ref_cpu_ms:.1f} ms of CPU "
          f"(ratio {ref_ms / infer_ms:.2f}); cropped to the objects "
          f"(crop_margin 16, {crop_frac:.0%} of the robot's front frame, mask included) {infer_ms_crop:.1f} ms; "
          f"training {stats.seconds:.1f} s ({stats.steps} steps)", flush=True)
    r = lambda v: round(float(v), 4)  # noqa: E731
    return {"trunk": model.cfg.trunk, "canonical": bool(model.cfg.canonical), "frozen": bool(model.cfg.frozen or not model.cfg.head),
            "dim": model.cfg.dim, "median_px": r(w["median_px"]), "pck5": r(w["pck5"]), "pck10": r(w["pck10"]), "pck5_chance": r(w["pck5_chance"]),
            "pck10_chance": r(w["pck10_chance"]), "pck5_shape_ceiling": r(w["pck5_shape"]), "pck10_shape_ceiling": r(w["pck10_shape"]), "pck10_cross": r(c["pck10"]), "pck10_cross_chance": r(c["pck10_chance"]),
            "pck5_rigid": r(w["pck5_rigid"]), "pck10_rigid": r(w["pck10_rigid"]),
            "pck10_demo_robot": r(d["pck10"]), "pck10_demo_robot_rigid": r(d["pck10_rigid"]), "pck10_demo_robot_chance": r(d["pck10_chance"]), "pck5_demo_robot": r(d["pck5"]),
            "median_px_demo_robot": r(d["median_px"]), "infer_ms": round(infer_ms, 1), "infer_cpu_ms": round(infer_cpu_ms, 1),
            "infer_ms_former_default": round(ref_ms, 1), "infer_cpu_ms_former_default": round(ref_cpu_ms, 1), "infer_ms_crop": round(infer_ms_crop, 1),
            "crop_fraction": r(crop_frac), "train_s": round(stats.seconds, 1),
            "train_steps": stats.steps, "train_pairs": stats.steps * cfg.pairs, "by_object": {k: {kk: r(vv) for kk, vv in v.summary().items() if v.shape_errors or "shape" not in kk} for k, v in per.items()},
            "within_by_surface": {k: {kk: r(vv) for kk, vv in v.items()} for k, v in surface.items()},
            "within_by_print": {k: {kk: r(vv) for kk, vv in v.items()} for k, v in surfaces.items()},
            "by_view_angle": {k: {kk: r(vv) for kk, vv in v.summary().items()} for k, v in by_angle.items()},
            "training_fit_pck10_by_gap": {str(g): r(sc.summary()["pck10"]) for g, sc in fitted.items()}, **track}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="within 30 s: few views, seconds of training")
    ap.add_argument("--seconds", type=float, default=300.0, help="training seconds per condition")
    ap.add_argument("--steps", type=int, default=TrainConfig.steps, help="most training steps per condition")
    ap.add_argument("--views", type=int, default=CollectConfig.views, help="training views per task scene")
    ap.add_argument("--held-out", type=int, default=12, help="held-out views per task scene")
    ap.add_argument("--points", type=int, default=60, help="query points per object and pair")
    ap.add_argument("--demo-scenes", type=int, default=3, help="demonstration scenes (seeds 1..N) per task")
    ap.add_argument("--rigid-threshold", type=float, default=RIGID_THRESHOLD, help="m: pairs within it agree on a rigid motion (the rigid figures)")
    ap.add_argument("--infer-reps", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (0: torch's default, one per core)")
    ap.add_argument("--plain", choices=("both", "textured", "plain"), default="both", help="which surface conditions")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--matches", type=int, default=None, help="matches per training pair (default: TrainConfig's)")
    ap.add_argument("--flip-p", type=float, default=None)
    ap.add_argument("--background-p", type=float, default=None)
    ap.add_argument("--crop", type=int, default=None)
    ap.add_argument("--dim", type=int, default=None, help="descriptor dimension")
    ap.add_argument("--nonmatches", type=int, default=None, help="shared non-matches per pair (0: per-match ones)")
    ap.add_argument("--base", type=int, default=None)
    ap.add_argument("--levels", type=int, default=None)
    ap.add_argument("--stride", type=int, default=None)
    ap.add_argument("--pairs", type=int, default=None, help="image pairs per step")
    ap.add_argument("--lr", type=float, default=None)
    ap.add_argument("--loss", choices=LOSSES, default=None, help="training loss (default: TrainConfig's)")
    ap.add_argument("--temperature", type=float, default=None, help="nce softmax temperature")
    ap.add_argument("--trunk", choices=("unet", "resnet34", "lite0", "xfeat"), default=None, help="descriptor trunk (default: TrainConfig's)")
    ap.add_argument("--frozen", action=argparse.BooleanOptionalAction, default=None, help="lite0, xfeat: train the head only")
    ap.add_argument("--canonical", action=argparse.BooleanOptionalAction, default=None, help="pose-canonical views for training and inference "
                    "(default: TrainConfig's)")
    ap.add_argument("--track", action="store_true", help="follow points on the can, mug and block through held-out demonstrations")
    ap.add_argument("--track-demos", type=int, default=2, help="--track: demonstrations per task (seeds 2001..)")
    ap.add_argument("--trunk-lr", type=float, default=None, help="lite0: the trunk's share of lr")
    ap.add_argument("--no-head", action="store_true", help="score the pretrained trunk's features as they are (--trunk lite0 or xfeat; no training)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--png", default="", help="write demonstration -> robot matches to this PNG ({tag}: textured/plain), "
                    "and the same made rigidly consistent beside it (<stem>-rigid.png)")
    ap.add_argument("--save-model", default="", help="save each condition's model ({tag}: textured/plain)")
    ap.add_argument("--model", default="", help="evaluate this saved model instead of training one ({tag}: textured/plain); "
                                                "train_s is the file's")
    args = ap.parse_args(argv)
    if args.quick:
        args.seconds, args.views, args.held_out, args.points, args.demo_scenes, args.infer_reps = 2.0, 8, 2, 20, 1, 2
        args.track_demos = 1
        args.quiet = True
    t0 = time.perf_counter()
    load_start = os.getloadavg()[0]
    os.environ.setdefault("VEG_TEXTURE_DIR", str(Path(tempfile.gettempdir()) / f"veg-textures-{os.getuid()}"))
    out: dict = {}
    with tempfile.TemporaryDirectory(prefix="veg-bench-desc-") as tmp:
        for textures in ((True, False) if args.plain == "both" else (args.plain == "textured",)):
            res = run_condition(textures, args, Path(tmp))
            if textures:
                out.update(res)
            else:
                out["plain"] = res
    if "pck10" not in out and "plain" in out:  # plain only: its figures are the headline
        out.update(out.pop("plain"))
    out["quick"] = bool(args.quick)
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    out["load_avg"] = [round(load_start, 1), round(os.getloadavg()[0], 1)]  # 1-min load average at start and end
    print(f"targets: pck10 >= 0.85, pck5 >= 0.7, pck10_demo_robot >= 0.6, infer_ms <= 40, train_s <= 300; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
