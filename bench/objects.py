"""bench/objects.py: the per-scene object detector on frames it never saw.

Trains on one task's demonstration and robot scenes (seed 0, at rest, no clutter: background
subtraction + synthetic data, no labels), then evaluates on other seeds: demonstration episodes
(the hand reaching, grasping, carrying: occlusion) and robot episodes with ``clutter=3`` and the
gripper swept over the objects. **Evaluation ground truth** is the simulator's segmentation and
object centres; it only scores, it never trains. An object counts where at least
``--min-visible`` of its pixels are visible; a miss scores IoU 0.

Figures: mean mask IoU, recall (detected with IoU >= 0.5), median 3D centroid error (cm, of the
detected ones), ms per 320x240 frame of the detector (median), training seconds, and Mask
R-CNN MobileNetV3's ms measured in the same run where torchvision is installed (else
``baseline_ms`` null with the reason). Timings are of a loaded, shared 2-core CPU: the JSON
line holds the 1-minute load average at the start and end of training and at the end (``load_avg``).

    PYTHONPATH=. python bench/objects.py            # full: the trainer's defaults (200 steps of 16 windows), 4 episodes
    PYTHONPATH=. python bench/objects.py --quick    # within 30 s: a 10 s training, few frames (a smoke test)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.objects import proposals as pr  # noqa: E402
from services.objects.config import TrainConfig  # noqa: E402
from services.objects.detector import baseline_ms  # noqa: E402
from services.objects.node import ObjectsNode  # noqa: E402
from services.objects.simscenes import episode_frames, training_pair  # noqa: E402
from services.objects.fitting import TrainingScene, train_and_save  # noqa: E402
from services.sim.node import SimNode  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--task", default="stack")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--batch", type=int, default=None)
    ap.add_argument("--model", default=None, help="evaluate this model file instead of training one (trained on --task seed 0)")
    ap.add_argument("--seeds", type=int, nargs="+", default=None, help="evaluation seeds (default 11 12; --quick 11)")
    ap.add_argument("--every", type=int, default=None, help="every n-th frame of each episode (default 3; --quick 10)")
    ap.add_argument("--min-visible", type=int, default=50)
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads for training and inference (0: one per core)")
    ap.add_argument("--out", default="/tmp/veg_bench_objects.pt")
    ap.add_argument("--snapshots", default=None, help="write one overlay PNG per rig (its middle evaluated frame) into this folder")
    args = ap.parse_args(argv)
    from common.training import set_threads

    set_threads(args.threads)
    d = TrainConfig()
    steps = args.steps or (60 if args.quick else d.steps)
    seeds = args.seeds or ([11] if args.quick else [11, 12])
    every = args.every or (10 if args.quick else 3)
    t_start = time.perf_counter()
    node = SimNode()
    scenes, truths = [], []
    for rig in ("demo", "robot"):
        full, empty, bare, truth = training_pair(node, args.task, 0, rig)
        scenes.append(TrainingScene(full, empty, bare))
        truths.append(truth)
    load_train = [round(os.getloadavg()[0], 1), None]
    if args.model:
        path = Path(args.model)
        train_s = None
    else:
        path, stats, _ = train_and_save(scenes, TrainConfig(out=args.out, steps=steps, batch=args.batch or (8 if args.quick else d.batch), progress=not args.quick,
                                                            threads=args.threads, max_seconds=10.0 if args.quick else 0.0))
        train_s = stats.seconds
        load_train[1] = round(os.getloadavg()[0], 1)
        first, last = stats.first_last()
        print(f"trained {stats.steps} steps in {stats.seconds:.1f} s, loss {first:.3f} -> {last:.3f}")
    obj = ObjectsNode.from_file(path)
    # which simulated object each model name is (evaluation only): the named proposals of the first training scene
    named = pr.name_proposals(pr.propose(scenes[0].frame, scenes[0].empty), obj.meta.get("train_config", {}).get("names") or ())
    sim_name = {p.name: max(truths[0].bodies, key=lambda n, p=p: (truths[0].mask(n) & p.mask).sum()) for p in named}
    print("objects:", ", ".join(f"{k} = {v}" for k, v in sim_name.items()))

    rows, ms = [], []
    for rig, var in (("demo", None), ("robot", {"clutter": 3})):
        for seed in seeds:
            obj.last.clear()
            frames = episode_frames(node, args.task, seed, rig, var, every=every)
            for i, (frame, truth) in enumerate(frames):
                msg = obj.process(frame)
                if args.snapshots and seed == seeds[0] and i == len(frames) // 2:
                    from services.objects.draw import save_overlay

                    save_overlay(Path(args.snapshots) / f"sim_{args.task}_{rig}.png", frame, msg)
                ms.append(msg.infer_ms)
                got = {o.name: o for o in msg.objects if not o.stale}
                for name, sn in sim_name.items():
                    gt = truth.mask(sn)
                    if gt.sum() < args.min_visible:
                        continue
                    o = got.get(name)
                    iou = float((o.mask.astype(bool) & gt).sum() / (o.mask.astype(bool) | gt).sum()) if o is not None else 0.0
                    err = float(np.linalg.norm(o.centroid - truth.centres[sn])) if o is not None and iou >= 0.5 else np.nan
                    rows.append((rig, seed, name, iou, err))
    node.close()
    iou = np.array([r[3] for r in rows])
    err = np.array([r[4] for r in rows])
    for rig in ("demo", "robot"):
        sel = np.array([r[0] == rig for r in rows])
        e = err[sel][np.isfinite(err[sel])]
        print(f"{rig:>5}: {sel.sum()} object-frames, IoU {iou[sel].mean():.3f}, recall {(iou[sel] >= 0.5).mean():.3f}, "
              f"centroid error median {np.median(e) * 100 if e.size else float('nan'):.2f} cm, 90th percentile {np.percentile(e, 90) * 100 if e.size else float('nan'):.2f} cm")
    base, why = baseline_ms(2 if args.quick else 5)
    result = {
        "task": args.task, "quick": args.quick, "object_frames": len(rows),
        "iou": round(float(iou.mean()), 3), "recall": round(float((iou >= 0.5).mean()), 3),
        "centroid_err_cm": round(float(np.nanmedian(err) * 100), 2) if np.isfinite(err).any() else None,
        "infer_ms": round(float(np.median(ms)), 1),
        "baseline_ms": None if base is None else round(base, 1),
        "train_s": None if train_s is None else round(train_s, 1),
    }
    print(f"infer {result['infer_ms']} ms per 320x240 frame (median of {len(ms)}); Mask R-CNN MobileNetV3: "
          f"{'%.1f ms' % base if base is not None else 'not measured: ' + why}")
    print(f"total {time.perf_counter() - t_start:.1f} s")
    if base is None:
        result["baseline_note"] = (f"not measured: {why}. The registry's torchvision for torch 2.13 (0.28.0) links libc10_cuda.so of the CUDA "
                                   "build of torch (about 5.5 GB), so its operators do not load beside the CPU torch here; the issue's "
                                   "figure (Mask R-CNN MobileNetV3 about 610 ms per 320x240 frame on these CPUs) is the issue's, not this run's")
    result["load_avg"] = {"train_start": load_train[0], "train_end": load_train[1], "eval_end": round(os.getloadavg()[0], 1)}
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
