"""Hand keypoints: 3D error, grasp/release timing and speed on held-out demonstrations; MediaPipe on real photos.

1. Simulated hand (the trained network, ``--model``, default the one shipped in ``services/hands/weights/``): held-out
   demonstrations of every task (scene seeds 0.. - training uses seeds >= 1000 - each with its own
   random look and a demo-camera pose drawn from a separate generator, never rendered in training),
   run by ``services.sim`` in-process and seen only through the rendered RGB-D frames (320x240).
   :func:`services.hands.node.parse_demonstration` lifts, smooths (Savitzky-Golay) and finds the
   grasp events. Against the simulator's ground truth (evaluation only):
   ``wrist_cm`` / ``mid_cm``: median 3D error of the wrist and of the thumb-index midpoint;
   ``err_cm``: the larger of the two; ``grasp_step_err``: mean |step difference| of the grasp
   and release events against those the hysteresis finds on the true aperture with no dwell (a
   missed or extra event costs the episode length); ``grasp_state_acc``: the share of frames whose
   open/closed state (what the controller's gripper schedule is made of) is the true one, mean
   over demos; ``infer_ms``: median detector time per frame.
2. Real hands (``.venv-mediapipe``, ``make mediapipe-env``): ``real_detect_rate`` over the
   photos in ../shared/data/real/hands (8 there: its README says 9, but the ninth was removed
   with the non-commercial samples), MediaPipe on each image as it is (static image mode, full
   model, confidence 0.5); ``real_detect_rate_retry``: the same, where a photo with no hand as
   it is gets the worker's retry views (zoomed out, mirrored, turned; lite model too, confidence
   0.3: ``services/hands/mediapipe_worker.py``); ``real_px_err``: median pixel error of the 21
   landmarks on the onehand10k samples (human ground truth); ``video_detect_rate`` over the
   video's frames (video mode). Without the environment these are null and the reason is printed.

``--quick``: two tasks, one seed, photos only, no retry views (about 30 s). Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common.tasks import TASKS, get_task  # noqa: E402
from services.hands.config import SHIPPED_MODEL, HandsConfig  # noqa: E402
from common.gripper import event_step_error, grasp_events  # noqa: E402

REAL = ROOT.parent / "shared" / "data" / "real" / "hands"
PHOTOS = sorted([*REAL.glob("mediapipe_samples/*.jpg"), *REAL.glob("mediapipe_samples/*.png"),
                 *REAL.glob("mmpose_testdata/onehand10k/*.jpg")])


def held_out_demo(task: str, seed: int, wide: bool = False):
    """(frames [(rgb, depth, K, T)], truth [(wrist, thumb, index)], true apertures, grasping) of one demo;
    ``wide``: its demo camera drawn over the whole viewpoint range (``services.hands.data.hemisphere_camera``)."""
    from services.hands.data import hemisphere_camera, random_variation
    from services.sim.node import SimNode, run_demonstration

    rng = np.random.default_rng(10_000 + 97 * seed + list(TASKS).index(task))  # not the training stream
    camera = hemisphere_camera(np.random.default_rng(20_000 + 97 * seed + list(TASKS).index(task))) if wide else None
    variation = random_variation(rng, camera)
    frames, truth, apertures, grasping = [], [], [], []
    with SimNode() as node:
        for hs in run_demonstration(node, task, seed, variation):
            f = node.render("front")
            frames.append((f.rgb, f.depth, f.K, f.T_table_camera))
            truth.append(np.stack([hs.keypoints[k] for k in ("wrist", "thumb_tip", "index_tip")]))
            apertures.append(hs.aperture)
            grasping.append(hs.grasping is not None)
    return frames, np.stack(truth), np.asarray(apertures), grasping


def bench_sim(model: str, tasks: list[str], seeds: list[int], config: HandsConfig, wide: bool = False) -> dict:
    from services.hands.node import SimBackend, parse_demonstration

    backend = SimBackend(model, threads=1)
    wrist, mid, step_errs, ms, rows, state_acc = [], [], [], [], [], []
    for task in tasks:
        for seed in seeds:
            frames, truth, ap_true, _ = held_out_demo(task, seed, wide)
            demo = parse_demonstration(backend, frames, config)
            ew = np.linalg.norm(demo.point("wrist") - truth[:, 0], axis=1)
            m_est = (demo.point("thumb_tip") + demo.point("index_tip")) / 2
            em = np.linalg.norm(m_est - (truth[:, 1] + truth[:, 2]) / 2, axis=1)
            st_true, ev_true = grasp_events(ap_true, config.close_below, config.open_above)  # the true events: no dwell
            se = event_step_error(demo.events, ev_true, get_task(task).episode_length)
            state_acc.append(float(np.mean([a == b for a, b in zip(demo.states, st_true)])))
            wrist += ew.tolist()
            mid += em.tolist()
            step_errs.append(se)
            ms += demo.infer_ms
            rows.append((task, seed, np.nanmedian(ew) * 100, np.nanmedian(em) * 100, demo.events, ev_true, se,
                         float(np.mean(demo.ok)), state_acc[-1]))
    print(f"{'task':<24}{'seed':>5}{'wrist cm':>10}{'mid cm':>8}{'measured':>10}{'states':>8}  events (found | true)")
    for task, seed, w, m, ev, evt, se, ok, acc in rows:
        print(f"{task:<24}{seed:>5}{w:>10.2f}{m:>8.2f}{ok:>10.2f}{acc:>8.2f}  {ev} | {evt}  step err {se:.2f}")
    out = {"wrist_cm": float(np.nanmedian(wrist) * 100), "mid_cm": float(np.nanmedian(mid) * 100),
           "grasp_step_err": float(np.mean(step_errs)), "infer_ms": float(np.median(ms)),
           "infer_ms_p90": float(np.percentile(ms, 90)), "demos": len(rows), "grasp_state_acc": float(np.mean(state_acc))}
    out["err_cm"] = max(out["wrist_cm"], out["mid_cm"])
    # the demonstrations whose hand the camera shows (measured in 90 % of frames or more): from a close camera
    # the hand leaves the picture, and no reading of the frames can time a grasp it does not show
    seen = [r[6] for r in rows if r[7] >= 0.9]
    out["grasp_step_err_seen"] = float(np.mean(seen)) if seen else None
    out["demos_seen"] = len(seen)
    return out


def validate_thresholds(model: str) -> None:
    """How the grasp band was picked: grids on validation demos (seeds 2000-2005 of every task - neither
    training seeds nor the bench's), each from the default camera and from one drawn over the viewpoint
    range, scored like the bench: the absolute band and dwell, then the band relative to each
    demonstration's own apertures (``common.gripper.RelativeBand``, what the parse uses)."""
    import itertools

    from common.gripper import CLOSE_BELOW, DWELL, OPEN_ABOVE, RELATIVE_BAND, RelativeBand, demo_states
    from services.hands.node import SimBackend, parse_demonstration

    backend = SimBackend(model, threads=1)
    series = []
    for task in TASKS:
        for seed in range(2000, 2006):
            for wide in (False, True):
                frames, _, ap_true, _ = held_out_demo(task, seed, wide)
                series.append((task, wide, ap_true, parse_demonstration(backend, frames, HandsConfig()).apertures))

    def score(band, dwell, close=CLOSE_BELOW, gap=OPEN_ABOVE - CLOSE_BELOW):
        errs = {False: [], True: []}
        for t, wide, tr, est in series:
            found = demo_states(est, close, close + gap, dwell, relative=band)[1]
            errs[wide].append(event_step_error(found, grasp_events(tr, CLOSE_BELOW, OPEN_ABOVE)[1], get_task(t).episode_length))
        return float(np.mean(errs[False])), float(np.mean(errs[True])), sum(e > 1 for v in errs.values() for e in v)

    print("absolute band: dwell, close_below, open_above -> mean step error (default view, view range), demos off by more than 1")
    for dwell, close, gap in itertools.product((1, 2, 3, 4), (0.075, 0.077, 0.079, 0.081), (0.003, 0.005, 0.007)):
        d, w, n = score(None, dwell, close, gap)
        print(f"dwell {dwell} close_below {close:.3f} open_above {close + gap:.3f}: {d:.2f}, {w:.2f}; {n} of {len(series)}")
    rows = []
    for lo, hi, c, o, mr, mo, dw in itertools.product((0.1, 0.2, 0.3), (0.8, 0.9), (0.2, 0.3, 0.4, 0.5), (0.35, 0.45, 0.55, 0.6),
                                                      (0.008, 0.012), (0.06, 0.07, 0.075), (2, 3)):
        if o > c:
            d, w, n = score(RelativeBand(lo, hi, c, o, mr, mo), dw)
            rows.append(((d + w) / 2, d, w, n, RelativeBand(lo, hi, c, o, mr, mo), dw))
    rows.sort(key=lambda r: (r[0], r[3]))
    print("relative band, best 10 by the mean of the two views:")
    for _mean, d, w, n, band, dw in rows[:10]:
        print(f"  {band} dwell {dw}: {d:.2f}, {w:.2f}; {n} of {len(series)}")
    d, w, n = score(RELATIVE_BAND, DWELL)
    print(f"the parse's: {RELATIVE_BAND} dwell {DWELL}: {d:.2f}, {w:.2f}; {n} of {len(series)}")


def bench_real(video: bool, retry: bool) -> dict:
    import cv2

    from services.hands.mediapipe_backend import MediaPipeHands, environment

    ok, why = environment()
    if not ok:
        print(f"real hands: skipped: {why}")
        return {"real_detect_rate": None, "real_detect_rate_retry": None, "real_px_err": None, "video_detect_rate": None}
    gt_file = REAL / "mmpose_testdata" / "onehand10k" / "test_onehand10k.json"
    gt = json.loads(gt_file.read_text())
    names = {im["id"]: im["file_name"] for im in gt["images"]}
    truth = {names[a["image_id"]]: np.asarray(a["keypoints"], float).reshape(21, 3) for a in gt["annotations"]}
    found, found_retry, px = 0, 0, []
    out: dict = {}
    with MediaPipeHands(timeout=120.0) as mp:  # the retry views of a 12-megapixel photo take tens of seconds
        for path in PHOTOS:
            rgb = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
            hands = mp.detect(rgb, static=True, retry=retry)
            found_retry += bool(hands)
            if hands and hands[0].view != "as is":
                print(f"  {path.name:<44} {'retry':<8} found only in the view {hands[0].view!r} (score {hands[0].score:.2f})")
                continue
            found += bool(hands)
            note = ""
            if hands and path.parent.name == "onehand10k" and path.name in truth:
                k = truth[path.name]
                lab = k[:, 2] > 0
                errs = [np.linalg.norm(h.uv - k[:, :2], axis=1)[lab] for h in hands]
                best = min(errs, key=np.median)
                px += best.tolist()
                note = f"median {np.median(best):.1f} px over {lab.sum()} labelled landmarks"
            print(f"  {path.name:<44} {'hand' if hands else 'NO HAND':<8} {note}")
        out["real_detect_rate"] = found / len(PHOTOS)
        out["real_detect_rate_retry"] = found_retry / len(PHOTOS) if retry else None
        out["real_px_err"] = float(np.median(px)) if px else None
        out["video_detect_rate"] = None
        if video:
            cap = cv2.VideoCapture(str(REAL / "mediapipe_samples" / "hand_landmarker_test_video.mp4"))
            hits, missed = 0, []
            n = 0
            while True:
                okf, bgr = cap.read()
                if not okf:
                    break
                if mp.detect(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), static=False):
                    hits += 1
                else:
                    missed.append(n)
                n += 1
            out["video_detect_rate"] = hits / max(n, 1)
            print(f"  video: a hand in {hits} of {n} frames; missed frames {missed[:20]}{' ...' if len(missed) > 20 else ''}")
    print(f"real photos: {found} of {len(PHOTOS)} with a hand as they are, "
          + (f"{found_retry} with the retry views" if retry else "retry views not tried (--quick)"))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="two tasks, one seed, photos only (~30 s)")
    ap.add_argument("--model", default=str(SHIPPED_MODEL), help="model file (default: the one shipped with the package)")
    ap.add_argument("--seeds", type=int, default=3, help="held-out scene seeds per task (0..N-1)")
    ap.add_argument("--no-real", action="store_true", help="skip the MediaPipe part")
    ap.add_argument("--views", action="store_true", help="also every demonstration seen from a camera drawn over the viewpoint "
                    "range (0.3-0.6 m, 30-70 deg up, +-60 deg azimuth), printed beside the default view's figures")
    ap.add_argument("--validate", action="store_true", help="only the grasp band grids (absolute, relative) on validation demos (seeds 2000-2005, both views)")
    a = ap.parse_args(argv)
    if a.validate:
        if not Path(a.model).is_file():
            ap.error(f"--model {a.model}: no model file (veg train hands)")
        validate_thresholds(a.model)
        return 0
    if a.seeds < 1:
        ap.error("--seeds must be at least 1")
    t0 = time.perf_counter()
    tasks = ["stack", "push-straight-grasped"] if a.quick else list(TASKS)
    seeds = [0] if a.quick else list(range(a.seeds))
    if not Path(a.model).is_file():
        print(f"sim hand: skipped: no model file {a.model} (train one: veg train hands)")
        res = {}
    else:
        res = bench_sim(a.model, tasks, seeds, HandsConfig())
        if a.views:
            print("== the same demonstrations, each from a camera drawn over the viewpoint range")
            wide = bench_sim(a.model, tasks, seeds, HandsConfig(), wide=True)
            res.update({f"views_{k}": v for k, v in wide.items() if k in ("err_cm", "wrist_cm", "mid_cm", "grasp_step_err", "grasp_state_acc")})
            print(f"{'':<24}{'default view':>14}{'view range':>12}")
            res.update({"views_grasp_step_err_seen": wide["grasp_step_err_seen"], "views_demos_seen": wide["demos_seen"]})
            for k in ("err_cm", "wrist_cm", "mid_cm", "grasp_step_err", "grasp_state_acc", "grasp_step_err_seen", "demos_seen"):
                left, right = (float("nan") if x is None else x for x in (res[k], wide[k]))
                print(f"{k:<24}{left:>14.2f}{right:>12.2f}")
    if res:
        print(f"sim hand: wrist {res['wrist_cm']:.2f} cm, thumb-index midpoint {res['mid_cm']:.2f} cm (median), "
              f"grasp/release step error {res['grasp_step_err']:.2f}, {res['infer_ms']:.1f} ms per 320x240 frame "
              f"(p90 {res['infer_ms_p90']:.1f}; 1 torch thread, shared loaded CPU)")
    if not a.no_real:
        res.update(bench_real(video=not a.quick, retry=not a.quick))
    res["seconds"] = round(time.perf_counter() - t0, 1)
    keys = ("err_cm", "grasp_step_err", "infer_ms", "real_detect_rate", "real_detect_rate_retry", "real_px_err", "video_detect_rate",
            "wrist_cm", "mid_cm", "infer_ms_p90", "grasp_state_acc", "demos", "seconds") + tuple(k for k in res if k.startswith("views_"))
    print(json.dumps({k: res.get(k) for k in keys}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
