"""``veg train hands``: render the simulated hand, train the keypoint network, save the model file.

    veg train hands                       # models/hands.pt
    veg train hands --ship                # rebuilds the model shipped with the package (services/hands/weights/)
    veg train hands --scenes 60 --held-demos 4 --steps 50 --out /tmp/tiny.pt   # a quick look
    veg train hands --init models/hands.pt --steps 600 --lr 1e-3 --out models/hands.pt   # a fine-tune

Renders ``--scenes`` random scenes (every task in turn, ``--poses`` hand poses each), ``--demos``
whole demonstrations and ``--held-demos`` demonstrations of the tasks that hold something with
every held frame from three camera poses (see :mod:`services.hands.data`), trains the coarse and the fine pass together with
:func:`common.training.train` (heatmaps, and the fine pass's depth residual: how far behind the
surface seen at a keypoint's pixel the keypoint is), measures pixel and 3D errors on held-back
renders (lifted as :mod:`services.hands.lift` does) and writes one model file with :func:`common.training.save_model`.
The hands service's default is the model shipped with the package (``--ship`` writes it, and beside it
``hands.json``: its sha256, size, settings, training seeds and held-back figures); :func:`ensure_model`
trains a model file only when none is there.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from common.training import choose_device, load_model, save_model, train
from services.hands.data import WIDE_VIEW_SHARE, Samples, generate, generate_held
from services.hands.lift import keypoint_depth, lift
from services.hands.net import (Detector, HandKeypointNet, NetSettings, crop_affine, crop_box, fine_input,
                                gaussian_targets, input_to_heat, to_tensor)

if TYPE_CHECKING:  # annotations only: torch is imported where it is used
    import torch

DEFAULT_MODEL = Path("models/hands.pt")
OCCLUDED_AMP = 0.5  # heatmap peak for a keypoint the camera does not see (hidden, but still located)
DZ_WEIGHT = 0.2  # loss per centimetre of depth-residual error
AP_WEIGHT = 0.6  # loss per centimetre of aperture error
CLOSED_BELOW = 0.08  # evaluate: a hand this closed (m, true tips) is on or near an object
MODEL_VERSION = 2  # meta "version": 1 the first models (no held-object renders), 2 with them
HELD_SEED = 3000  # first scene seed of the held-object demonstrations (not training 1000.., validation 2000-2005, bench < 1000)


def depth_residuals(data: Samples) -> np.ndarray:
    """(N, K) optical-axis distance from the surface read at the true pixel to the true keypoint (NaN: no depth)."""
    out = np.full(data.visible.shape, np.nan)
    for i in range(len(data)):
        T = data.T[i]
        z_true = (data.xyz[i] - T[:3, 3]) @ T[:3, 2]
        for k, (u, v) in enumerate(data.uv[i]):
            out[i, k] = z_true[k] - keypoint_depth(data.depth[i], u, v)
    return out


def _augment(img: np.ndarray, uv: np.ndarray, amp: np.ndarray, rng: np.random.Generator) -> None:
    """In place: colour jitter, noise and, sometimes, an occluding box (keypoints under it: hidden)."""
    f = img.astype(np.float32)
    f = f * rng.uniform(0.7, 1.3, 3) + rng.uniform(-25, 25)
    f += rng.normal(0, rng.uniform(0, 6), f.shape)
    h, w = img.shape[:2]
    if rng.uniform() < 0.3:
        bw, bh = rng.uniform(0.1, 0.45) * w, rng.uniform(0.1, 0.45) * h
        x0, y0 = rng.uniform(-bw / 2, w - bw / 2), rng.uniform(-bh / 2, h - bh / 2)
        xa, ya, xb, yb = int(max(x0, 0)), int(max(y0, 0)), int(min(x0 + bw, w)), int(min(y0 + bh, h))
        f[ya:yb, xa:xb] = rng.uniform(0, 255, 3)
        inside = (uv[:, 0] >= xa) & (uv[:, 0] < xb) & (uv[:, 1] >= ya) & (uv[:, 1] < yb)
        amp[inside] = np.minimum(amp[inside], OCCLUDED_AMP)
    img[:] = np.clip(f, 0, 255).astype(np.uint8)


def make_batches(data: Samples, s: NetSettings, batch: int, seed: int = 0):
    """``batches(step)`` for :func:`common.training.train`: coarse and fine inputs and targets."""
    import torch

    rng = np.random.default_rng(seed)
    n, h, w = data.rgb.shape[:3]
    small = np.stack([cv2.resize(im, (s.coarse_w, s.coarse_h), interpolation=cv2.INTER_AREA) for im in data.rgb])
    scale = np.array([s.coarse_w / w, s.coarse_h / h])
    ch, cw, fh = s.coarse_h // 2, s.coarse_w // 2, s.fine_size // 2
    dz_all = np.clip(depth_residuals(data), -0.15, 0.15)
    ti = [s.keypoints.index("thumb_tip"), s.keypoints.index("index_tip")]
    ap_all = np.linalg.norm(data.xyz[:, ti[0]] - data.xyz[:, ti[1]], axis=1).astype(np.float32)

    def batches(step: int):
        idx = rng.integers(0, n, batch)
        cin = small[idx].copy()
        fin = np.zeros((batch, s.fine_size, s.fine_size, 3), np.uint8)
        fdep = np.zeros((batch, s.fine_size, s.fine_size), np.float32)
        cxy = np.zeros((batch, len(s.keypoints), 2), np.float32)
        fxy = np.zeros_like(cxy)
        camp = np.where(data.visible[idx], 1.0, OCCLUDED_AMP).astype(np.float32)
        famp = camp.copy()
        for b, i in enumerate(idx):
            uv = data.uv[i]
            inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
            camp[b, ~inside] = 0.0
            uvc = (uv + 0.5) * scale - 0.5
            _augment(cin[b], uvc, camp[b], rng)
            cxy[b] = input_to_heat(uvc)
            cx, cy, side = crop_box(uv)
            side *= rng.uniform(0.8, 1.25)
            cx, cy = cx + rng.normal(0, 0.08 * side), cy + rng.normal(0, 0.08 * side)
            A = crop_affine(cx, cy, side, s.fine_size)
            fin[b], fdep[b] = fine_input(data.rgb[i], data.depth[i], A, s.fine_size)
            for _ in range(int(rng.integers(0, 3))):  # depth holes
                x0, y0 = rng.integers(0, s.fine_size, 2)
                fdep[b, y0:y0 + int(rng.integers(2, 12)), x0:x0 + int(rng.integers(2, 12))] = 0.0
            uvf = uv @ A[:, :2].T + A[:, 2]
            famp[b, (uvf < 0).any(1) | (uvf >= s.fine_size).any(1)] = 0.0
            _augment(fin[b], uvf, famp[b], rng)
            fxy[b] = input_to_heat(uvf)
        dz = dz_all[idx]
        dz_ok = (np.isfinite(dz) & (famp > 0)).astype(np.float32)
        return (to_tensor(cin), torch.from_numpy(gaussian_targets(cxy, camp, ch, cw, s.sigma)),
                to_tensor(fin, fdep), torch.from_numpy(gaussian_targets(fxy, famp, fh, fh, s.sigma)),
                torch.from_numpy(np.nan_to_num(dz).astype(np.float32)), torch.from_numpy(dz_ok),
                torch.from_numpy(ap_all[idx]))

    return batches


def loss_fn(model: HandKeypointNet, batch) -> "torch.Tensor":
    """Sum of squared heatmap errors per keypoint map, mean over maps, both passes; plus the fine
    pass's depth residual at the keypoint (L1, centimetres, pooled with the target heatmap) and its
    aperture (L1, centimetres)."""
    dev = next(model.parameters()).device
    cin, ct, fin, ft, dzt, dzok, apt = (t.to(dev) for t in batch)
    lc = ((model.coarse(cin) - ct) ** 2).sum((2, 3)).mean()
    heat, dzp, ap = model.fine(fin)
    lf = ((heat - ft) ** 2).sum((2, 3)).mean()
    pooled = (dzp * ft).sum((2, 3)) / ft.sum((2, 3)).clamp_min(1e-6)
    ldz = ((pooled - dzt).abs() * dzok).sum() / dzok.sum().clamp_min(1.0) * 100.0
    lap = (ap - apt).abs().mean() * 100.0
    return lc + lf + DZ_WEIGHT * ldz + AP_WEIGHT * lap


def evaluate(model: HandKeypointNet, data: Samples) -> dict:
    """Median pixel and 3D error per keypoint on held-back renders (lifted as the service does)."""
    det = Detector(model)
    ti = [model.settings.keypoints.index("thumb_tip"), model.settings.keypoints.index("index_tip")]
    px, e3, eap = [], [], []
    for i in range(len(data)):
        d = det(data.rgb[i], data.depth[i])
        px.append(np.linalg.norm(d.uv - data.uv[i], axis=1))
        e3.append(np.linalg.norm(lift(d.uv, data.depth[i], data.K[i], data.T[i], d.dz) - data.xyz[i], axis=1))
        eap.append(abs(d.aperture - np.linalg.norm(data.xyz[i, ti[0]] - data.xyz[i, ti[1]])))
    eap = np.asarray(eap)
    closed = np.linalg.norm(data.xyz[:, ti[0]] - data.xyz[:, ti[1]], axis=1) < CLOSED_BELOW
    return {"val_px": np.nanmedian(px, 0).round(2).tolist(), "val_cm": (np.nanmedian(e3, 0) * 100).round(2).tolist(),
            "val_aperture_cm": round(float(np.median(eap)) * 100, 2),
            "val_aperture_closed_cm": round(float(np.median(eap[closed])) * 100, 2) if closed.any() else None,
            "val_closed_frames": int(closed.sum())}


def train_model(out: Path = DEFAULT_MODEL, scenes: int = 300, poses: int = 10, steps: int = 4000, batch: int = 24,
                lr: float = 3e-3, seed: int = 1000, device: str = "cpu", width: int = 16, progress: bool = True,
                max_seconds: float = 0.0, data: Samples | None = None, threads: int = 1, demos: int = 36,
                held_demos: int = 48, held_seed: int = HELD_SEED, held_data: Samples | None = None,
                init: str | Path | None = None, wide_share: float = WIDE_VIEW_SHARE) -> tuple[Path, HandKeypointNet, dict]:
    """Render, train, measure on held-back renders and save; returns (path, model, meta).

    The renders: ``scenes`` random scenes x ``poses`` hand poses and ``demos`` whole
    demonstrations (:func:`services.hands.data.generate`, scene seeds ``seed``..; or ``data``),
    plus ``held_demos`` demonstrations of the tasks that hold something, every held frame from
    three camera poses (:func:`services.hands.data.generate_held`, seeds ``held_seed``..; or
    ``held_data``). ``init``: a model file to start from (a fine-tune): its settings are kept
    and the file written records it as the parent (``meta["parent"]``: file, sha256, its meta).
    ``threads``: torch CPU threads (1 by default: on a shared, loaded CPU more threads made the
    steps several times slower, measured).
    """
    import hashlib

    import torch

    torch.manual_seed(seed)
    device = choose_device(device)
    if threads > 0:
        torch.set_num_threads(threads)
    if data is None:
        data = generate(scenes, poses, seed=seed, progress=progress, n_demos=demos, wide_share=wide_share)
    if held_data is None and held_demos > 0:
        held_data = generate_held(held_demos, held_seed, progress=progress, wide_share=wide_share)
    n_held = len(held_data) if held_data is not None else 0
    if n_held:
        data = Samples.concat([data, held_data])
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(data))  # held-back renders from every kind of scene
    data = data[order]
    n_cal = max(1, min(200, len(data) // 10))
    cal = data[-n_cal:]
    train_set = data[:-n_cal] if len(data) > n_cal else data
    parent = None
    if init is not None:
        loaded = load_model(init, HandKeypointNet)
        model, settings = loaded.model, loaded.settings
        parent = {"file": str(init), "sha256": hashlib.sha256(Path(init).read_bytes()).hexdigest(),
                  "meta": loaded.meta, "steps": loaded.stats.steps if loaded.stats else None}
    else:
        settings = NetSettings(width=width)
        model = HandKeypointNet(settings)
    stats = train(model, loss_fn, make_batches(train_set, settings, batch, seed), steps, lr=lr, device=device,
                  progress=progress, desc="fine-tune hands" if init is not None else "train hands", max_seconds=max_seconds,
                  schedule_by_time=True)  # with max_seconds: the rate decays by whichever ends first
    model.to("cpu").eval()
    meta = {**evaluate(model, cal), "version": MODEL_VERSION, "train_frames": len(train_set), "scenes": scenes,
            "poses": poses, "demos": demos, "scene_seeds": [seed, seed + scenes + demos - 1],
            "held_demos": held_demos if n_held else 0, "held_frames": n_held, "wide_view_share": wide_share,
            "held_seeds": [held_seed, held_seed + held_demos - 1] if n_held else None,
            "training": {"steps": steps, "batch": batch, "lr": lr, "seed": seed, "max_seconds": max_seconds},
            "parent": parent}
    path = save_model(out, model, settings, stats, meta)
    return path, model, meta


def ensure_model(path: Path = DEFAULT_MODEL, progress: bool = True, **kw) -> Path:
    """The model file at ``path``; trains it first when there is none (what ``veg imitate`` calls)."""
    path = Path(path)
    if path.is_file():
        load_model(path, HandKeypointNet)  # a damaged or foreign file is an error, not retrained over
        return path
    print(f"hands: no model file at {path}; training one (veg train hands)", file=sys.stderr)
    return train_model(path, progress=progress, **kw)[0]


def write_manifest(path: Path, meta: dict, argv: list[str]) -> Path:
    """``hands.json`` beside a shipped model: what it is (sha256, bytes), how it was made (the command, its
    settings and training seeds) and what it measured on its held-back renders."""
    data = Path(path).read_bytes()
    manifest = {"file": Path(path).name, "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data),
                "command": "veg train hands " + " ".join(argv), "meta": meta}
    out = Path(path).with_suffix(".json")
    out.write_text(json.dumps(manifest, indent=2, default=float) + "\n")
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="veg train hands", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(DEFAULT_MODEL), help="model file to write")
    ap.add_argument("--ship", action="store_true", help="write the model shipped with the package (services/hands/weights/hands.pt) "
                    "and its hands.json, instead of --out")
    ap.add_argument("--scenes", type=int, default=300, help="random scenes to render")
    ap.add_argument("--poses", type=int, default=10, help="hand poses rendered per scene")
    ap.add_argument("--demos", type=int, default=36, help="whole scripted demonstrations rendered too (every other frame)")
    ap.add_argument("--steps", type=int, default=4000, help="training steps")
    ap.add_argument("--batch", type=int, default=24)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--width", type=int, default=16, help="channels of the network's first stage")
    ap.add_argument("--seed", type=int, default=1000, help="first scene seed (benchmarks hold out seeds below 1000)")
    ap.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    ap.add_argument("--max-seconds", type=float, default=0.0, help="stop training after this long (0: no limit)")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (0: torch's default)")
    ap.add_argument("--data-cache", default="", help="npz of rendered samples: read if there, else written")
    ap.add_argument("--held-demos", type=int, default=48,
                    help="demonstrations of the holding tasks rendered with every held frame from 3 camera poses (0: none)")
    ap.add_argument("--held-seed", type=int, default=HELD_SEED, help="their first scene seed")
    ap.add_argument("--held-cache", default="", help="npz of the held-object renders: read if there, else written")
    ap.add_argument("--wide-share", type=float, default=WIDE_VIEW_SHARE,
                    help="share of the scenes whose demo camera is drawn over the whole viewpoint range (0.3-0.6 m, 30-70 deg up, "
                         "+-60 deg azimuth); the rest jittered about the default")
    ap.add_argument("--init", default="", help="fine-tune: start from this model file (recorded as the parent)")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    if a.ship and a.out != str(DEFAULT_MODEL):
        ap.error("--ship writes the shipped model (services/hands/weights/hands.pt): give --ship or --out, not both")
    if a.demos < 0:
        ap.error(f"--demos {a.demos}: must not be negative")
    for name in ("scenes", "poses", "steps", "batch", "width"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} {getattr(a, name)}: must be at least 1")
    if a.seed < 1000:
        ap.error(f"--seed {a.seed}: scene seeds below 1000 are held out for evaluation (bench/hands.py)")
    if a.held_demos < 0:
        ap.error(f"--held-demos {a.held_demos}: must not be negative")
    if a.held_demos:
        lo, hi = a.held_seed, a.held_seed + a.held_demos - 1
        clash = [name for name, (l2, h2) in (("the bench's held-out seeds (below 1000)", (0, 999)),
                                             ("the validation seeds 2000-2005 (bench/hands.py --validate)", (2000, 2005)),
                                             ("the scene seeds (--seed ..)", (a.seed, a.seed + a.scenes + a.demos - 1)))
                 if lo <= h2 and l2 <= hi]
        if clash:
            ap.error(f"--held-seed {a.held_seed}: seeds {lo}-{hi} overlap {', '.join(clash)}")
    if a.init and not Path(a.init).is_file():
        ap.error(f"--init {a.init}: no such model file")
    try:
        choose_device(a.device)
    except ValueError as e:
        ap.error(str(e))
    if not 0.0 <= a.wide_share <= 1.0:
        ap.error(f"--wide-share {a.wide_share}: a share in [0, 1]")
    data = Samples.cached(a.data_cache, lambda: generate(a.scenes, a.poses, seed=a.seed, progress=True, n_demos=a.demos,
                                                         wide_share=a.wide_share)) if a.data_cache else None
    held = Samples.cached(a.held_cache, lambda: generate_held(a.held_demos, a.held_seed, progress=True, wide_share=a.wide_share)) \
        if a.held_demos and a.held_cache else None
    from services.hands.config import SHIPPED_MODEL

    out = SHIPPED_MODEL if a.ship else Path(a.out)
    path, model, meta = train_model(out, a.scenes, a.poses, a.steps, a.batch, a.lr, a.seed, a.device, a.width,
                                    data=data, max_seconds=a.max_seconds, threads=a.threads, demos=a.demos,
                                    held_demos=a.held_demos, held_seed=a.held_seed, held_data=held, init=a.init or None,
                                    wide_share=a.wide_share)
    if a.ship:
        print(f"hands: the shipped model's manifest {write_manifest(path, meta, list(argv if argv is not None else sys.argv[1:]))}")
    print(f"hands: saved {path}; held-back renders: median px {meta['val_px']}, 3D cm {meta['val_cm']}, "
          f"aperture cm {meta['val_aperture_cm']} (hands closed below {CLOSED_BELOW * 100:.0f} cm: {meta['val_aperture_closed_cm']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
