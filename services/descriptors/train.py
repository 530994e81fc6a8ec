"""``veg train descriptors``: dense descriptors from multi-view self-supervision.

    veg collect views --task push-straight --scenes 2 --views 300 --out out/views.mcap
    veg train descriptors --views out/views.mcap --out out/descriptors.pt --seconds 300

Each step takes one pair of frames of one scene (two wrist views), samples matches on the
objects from depth and poses (``correspondence``) and ``nonmatches_per_match`` non-matches per
match, and minimises InfoNCE over the pair's matches and non-matches (``loss.info_nce``, the
default) or Dense Object Nets' pixelwise contrastive loss (``--loss contrastive``) with Adam
(``common.training``).
Augmentation, independently per image: the background (every pixel off the object mask)
replaced by random texture with ``background_p`` (Dense Object Nets' background
randomisation, so that descriptors rest on the objects), a 180-degree turn with ``flip_p``
(both axes flipped: a camera roll; a mirror flip would teach the net that mirrored print
matches), small brightness/contrast changes. Training runs on ``crop`` x ``crop`` windows
around the matched objects (the net is fully convolutional; objects are 15-60 px, so whole
frames spend most of the time on table).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from common import training
from common.config import add_dataclass_arguments, dataclass_from_args
from services.descriptors.collect import read_views
from services.descriptors.config import TrainConfig
from services.descriptors.correspondence import MaskConfig, Pairs, View, sample_pairs
from services.descriptors.loss import contrastive, contrastive_shared, info_nce
from services.descriptors.net import PRETRAINED, DescriptorNet, NetConfig
from services.descriptors.pretrained import check_weights

log = logging.getLogger("veg.descriptors.train")


def load_scenes(path: str | Path, holdout: int = 0, mask: MaskConfig = MaskConfig()) -> tuple[list[list[View]], list[list[View]], dict]:
    """(training views per scene, held-out views per scene, what the file says about its scenes)."""
    scenes = read_views(path)
    train, held = [], []
    for s in scenes:
        views = [View.of(f, mask) for f in s.frames]
        views = [v for v in views if v.mask.sum() >= 20]  # a view that missed the objects teaches nothing
        cut = max(len(views) - holdout, 2) if holdout else len(views)
        train.append(views[:cut])
        held.append(views[cut:])
    info = {"scenes": [{"task": s.task, "seed": s.seed, "variation": s.variation, "frames": len(s.frames)} for s in scenes]}
    return train, held, info


# --------------------------------------------------------------------------- augmentation


def random_background(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) uint8 random texture: noise, stripes or blotches of random colours."""
    import cv2

    h, w = shape
    kind = int(rng.integers(3))
    c0, c1 = rng.integers(0, 256, 3), rng.integers(0, 256, 3)
    if kind == 0:
        img = rng.integers(0, 256, (max(h // 8, 1), max(w // 8, 1), 3)).astype(np.uint8)
        return cv2.resize(img, (w, h), interpolation=cv2.INTER_LINEAR)
    if kind == 1:
        yy, xx = np.mgrid[0:h, 0:w]
        a = rng.uniform(0, np.pi)
        t = (np.sin((xx * np.cos(a) + yy * np.sin(a)) * rng.uniform(0.05, 0.5)) > 0)[..., None]
        return np.where(t, c0, c1).astype(np.uint8)
    img = np.tile(c0.astype(np.uint8), (h, w, 1))
    for _ in range(int(rng.integers(3, 12))):
        cv2.circle(img, (int(rng.integers(w)), int(rng.integers(h))), int(rng.integers(5, 40)),
                   tuple(int(v) for v in rng.integers(0, 256, 3)), -1)
    return img


def augment(rgb: np.ndarray, mask: np.ndarray, rng: np.random.Generator, background_p: float) -> np.ndarray:
    out = rgb
    if rng.uniform() < background_p:
        out = np.where(mask[..., None], rgb, random_background(mask.shape, rng))
    gain, bias = rng.uniform(0.8, 1.2), rng.uniform(-20, 20)
    return np.clip(out.astype(np.float32) * gain + bias, 0, 255).astype(np.uint8)


def _window(centre: np.ndarray, size: int, shape: tuple[int, int], rng: np.random.Generator) -> tuple[int, int, int, int]:
    """(r0, c0, r1, c1) of a ``size`` window near ``centre``, inside the image."""
    h, w = shape
    sh, sw = min(size, h), min(size, w)
    r = int(np.clip(centre[0] - sh // 2 + rng.integers(-sh // 4, sh // 4 + 1), 0, h - sh))
    c = int(np.clip(centre[1] - sw // 2 + rng.integers(-sw // 4, sw // 4 + 1), 0, w - sw))
    return r, c, r + sh, c + sw


def _inside(px: np.ndarray, win) -> np.ndarray:
    r0, c0, r1, c1 = win
    return (px[:, 0] >= r0) & (px[:, 0] < r1) & (px[:, 1] >= c0) & (px[:, 1] < c1)


@dataclass
class Batch:
    images: torch.Tensor  # (2, 3, h, w) float
    match_a: torch.Tensor
    match_b: torch.Tensor
    nonmatch_a: torch.Tensor
    nonmatch_b_object: torch.Tensor
    nonmatch_b_background: torch.Tensor
    shared: bool = False  # non-matches shared by all matches (``loss.contrastive_shared``; nonmatch_a empty)


def make_batch(a: View, b: View, pairs: Pairs, cfg: TrainConfig, rng: np.random.Generator, device: str = "cpu") -> Batch | None:
    """Crop, augment and flip one pair; pixel arrays follow. ``None`` if no match survives the crop."""
    if cfg.crop:  # each view's own size: pose-canonical canvases differ
        k = int(rng.integers(len(pairs.match_a)))
        wa, wb = _window(pairs.match_a[k], cfg.crop, a.depth.shape, rng), _window(pairs.match_b[k], cfg.crop, b.depth.shape, rng)
    else:
        wa, wb = (0, 0, *a.depth.shape), (0, 0, *b.depth.shape)
    keep = _inside(pairs.match_a, wa) & _inside(pairs.match_b, wb)
    if not keep.any():
        return None
    shared = cfg.nonmatches > 0
    if shared:  # B pixels of the crop, half on its objects, half background, for all matches
        r0, c0, r1, c1 = wb
        groups = {"match_a": (pairs.match_a[keep], "a"), "match_b": (pairs.match_b[keep], "b"),
                  "nonmatch_a": (np.zeros((0, 2), int), "a")}
        for name, sel in (("nonmatch_b_object", b.mask[r0:r1, c0:c1]), ("nonmatch_b_background", ~b.mask[r0:r1, c0:c1])):
            px = np.argwhere(sel)
            n = min(len(px), cfg.nonmatches // 2)
            groups[name] = (px[rng.choice(len(px), n, replace=False)] + [r0, c0] if n else np.zeros((0, 2), int), "b")
    else:
        n_obj = len(pairs.nonmatch_b_object)
        na_o, na_b = pairs.nonmatch_a[:n_obj], pairs.nonmatch_a[n_obj:]
        ko = _inside(na_o, wa) & _inside(pairs.nonmatch_b_object, wb)
        kb = _inside(na_b, wa) & _inside(pairs.nonmatch_b_background, wb)
        groups = {"match_a": (pairs.match_a[keep], "a"), "match_b": (pairs.match_b[keep], "b"),
                  "nonmatch_a": (np.concatenate([na_o[ko], na_b[kb]]), "a"),
                  "nonmatch_b_object": (pairs.nonmatch_b_object[ko], "b"), "nonmatch_b_background": (pairs.nonmatch_b_background[kb], "b")}
    imgs, shifted = [], {}
    flips = {}
    for side, view, win in (("a", a, wa), ("b", b, wb)):
        r0, c0, r1, c1 = win
        rgb = augment(view.rgb[r0:r1, c0:c1], view.mask[r0:r1, c0:c1], rng, cfg.background_p)
        flips[side] = not cfg.canonical and rng.uniform() < cfg.flip_p
        if flips[side]:
            rgb = rgb[::-1, ::-1]
        imgs.append(np.ascontiguousarray(rgb))
    for name, (px, side) in groups.items():
        r0, c0, r1, c1 = wa if side == "a" else wb
        q = px - np.array([r0, c0])
        if flips[side]:
            q = np.array([r1 - r0 - 1, c1 - c0 - 1]) - q
        shifted[name] = torch.from_numpy(q.astype(np.int64)).to(device)
    images = torch.from_numpy(np.stack(imgs)).to(device).permute(0, 3, 1, 2).float()
    return Batch(images, **shifted, shared=shared)


class PairSampler:
    """``batches(step)`` for ``common.training.train``: a random pair of one scene each step."""

    def __init__(self, scenes: list[list[View]], cfg: TrainConfig, device: str = "cpu"):
        self.scenes = [s for s in scenes if len(s) >= 2]
        if cfg.canonical:
            self.scenes = [[canonical_view(v) for v in s] for s in self.scenes]
        if not self.scenes:
            raise ValueError("no scene has two views with objects in sight: collect more views")
        self.cfg, self.device = cfg, device
        self.rng = np.random.default_rng(cfg.seed)
        self.misses = 0

    def __call__(self, _step: int) -> list[Batch]:
        """``cfg.pairs`` pairs (same crop size: the images go through the net as one batch)."""
        return [self.pair() for _ in range(self.cfg.pairs)]

    def pair(self) -> Batch:
        for _ in range(200):
            views = self.scenes[int(self.rng.integers(len(self.scenes)))]
            i, j = self.rng.choice(len(views), 2, replace=False)
            per_match = 0 if self.cfg.nonmatches else self.cfg.nonmatches_per_match
            pairs = sample_pairs(views[i], views[j], self.rng, self.cfg.matches, per_match)
            batch = make_batch(views[i], views[j], pairs, self.cfg, self.rng, self.device) if pairs else None
            if batch is not None:
                return batch
            self.misses += 1
        raise RuntimeError("200 pairs in a row without a match: the views do not overlap")


def loss_fn(margin: float, kind: str = "contrastive", temperature: float = 1.0):
    """The mean over the step's pairs of each pair's loss (one forward pass for all)."""
    def fn(model, batches: "list[Batch] | Batch"):
        batches = [batches] if isinstance(batches, Batch) else batches
        d = model(torch.cat([b.images for b in batches]))
        total = 0
        for k, b in enumerate(batches):
            da, db = d[2 * k], d[2 * k + 1]
            if kind != "contrastive":  # nce, both
                nb = torch.cat([b.nonmatch_b_object, b.nonmatch_b_background])
                total = total + info_nce(da, db, b.match_a, b.match_b, nb, temperature)[0]
            if kind == "nce":
                continue
            if b.shared:
                loss, _ = contrastive_shared(da, db, b.match_a, b.match_b, b.nonmatch_b_object, b.nonmatch_b_background, margin)
            else:
                loss, _ = contrastive(da, db, b.match_a, b.match_b, b.nonmatch_a, b.nonmatch_b_object, b.nonmatch_b_background, margin)
            total = total + loss
        return total / len(batches)
    return fn


def net_config(cfg: TrainConfig) -> NetConfig:
    return NetConfig(dim=cfg.dim, trunk=cfg.trunk, base=cfg.base, levels=cfg.levels, stride=cfg.stride, norm=cfg.norm,
                     frozen=cfg.frozen, canonical=cfg.canonical)


def canonical_view(v: View, mask: MaskConfig = MaskConfig()) -> View:
    """The view turned to its pose-canonical image (``common.canonical``), as a view of its own:
    the canvas is the image of the same camera rolled about its optical axis (K', T'), so
    correspondences, masks and sampling work on it unchanged."""
    from common.canonical import turn_for

    from services.descriptors.correspondence import object_mask

    turn = turn_for(v.K, v.T, v.depth.shape)
    K, T = turn.camera(v.K, v.T)
    depth = turn.image(v.depth.astype(np.float32), nearest=True)
    out = View(turn.image(v.rgb), depth, K, T)
    out.mask = object_mask(depth, K, T, mask)
    return out


def fit(scenes: list[list[View]], cfg: TrainConfig, progress: bool = True) -> tuple[DescriptorNet, training.TrainStats]:
    device = training.choose_device(cfg.device)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    model = DescriptorNet(net_config(cfg))
    groups = model.trunk.param_groups(cfg.lr, cfg.trunk_lr) if hasattr(model.trunk, "param_groups") else None
    stats = training.train(model, loss_fn(cfg.margin, cfg.loss, cfg.temperature), PairSampler(scenes, cfg, device), cfg.steps, lr=cfg.lr, device=device,
                           progress=progress, desc="descriptors", max_seconds=cfg.seconds,
                           schedule_by_time=True, params=groups)
    return model, stats


def view_files(views: str) -> list[Path]:
    """The comma-separated views files of ``--views``; a missing one is named."""
    files = [Path(v.strip()) for v in views.split(",") if v.strip()]
    if not files:
        raise ValueError("--views is required (files written by `veg collect views`, comma-separated)")
    for f in files:
        if not f.is_file():
            raise ValueError(f"--views {f}: no such file")
    return files


def train_and_save(cfg: TrainConfig, progress: bool = True) -> tuple[Path, training.TrainStats, DescriptorNet]:
    scenes, info = [], {"scenes": []}
    for f in view_files(cfg.views):
        got, _held, inf = load_scenes(f, cfg.holdout)
        scenes += got
        info["scenes"] += inf["scenes"]
    model, stats = fit(scenes, cfg, progress)
    meta = {"views": str(cfg.views), "train": {k: v for k, v in cfg.__dict__.items()}, **info}
    if getattr(model.trunk, "weights", None):  # the pretrained trunk it was built on
        meta["trunk_weights"] = model.trunk.weights
    path = training.save_model(cfg.out, model, model.cfg, stats, meta)
    return path, stats, model


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="veg train descriptors", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n", 2)[2])
    add_dataclass_arguments(parser, TrainConfig)
    args = parser.parse_args(argv)
    logging.basicConfig(level="INFO", format="%(levelname).1s %(name)s: %(message)s", stream=sys.stderr)
    try:
        cfg = dataclass_from_args(TrainConfig, args)
        view_files(cfg.views)
        net_config(cfg)
        if cfg.trunk in PRETRAINED:  # the package and its weights file, before the views are read
            check_weights(cfg.trunk)
        training.choose_device(cfg.device)
    except ValueError as e:
        parser.error(str(e))
    try:
        path, stats, model = train_and_save(cfg)
    except (ValueError, RuntimeError) as e:
        print(f"veg train descriptors: {e}", file=sys.stderr)
        return 1
    first, last = stats.first_last()
    print(f"{path}: {model.parameters_count() / 1e6:.2f} M parameters, D={model.cfg.dim}; {stats.steps} steps in "
          f"{stats.seconds:.1f} s on {stats.device}, loss {first:.3f} -> {last:.3f}")
    print(json.dumps({"model": str(path), "trunk": model.cfg.trunk, "canonical": model.cfg.canonical, "dim": model.cfg.dim,
                      "steps": stats.steps, "seconds": round(stats.seconds, 1), "loss": [round(first, 4), round(last, 4)]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
