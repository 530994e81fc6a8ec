"""Synthetic training images from background-subtraction crops (paper, "Synthetic data augmentation").

Each image: one of the training scenes' empty-workspace frames as background (brightness
jittered, sometimes flipped), then every object's crop (from any training scene) pasted with a
random translation, scale, rotation, horizontal flip and intensity change, in random depth
order and often overlapping another object, then distractor crops (random shapes in colours
away from the objects' hues) and, partly in front of an object, the hand's or gripper's crop
(the difference between the empty workspace and the bare table; or, 40 % of the time, a narrow
strip of it, like a finger across the object). Nothing is labelled by hand:
the generator knows where it pasted everything, so it returns

* ``semantic`` (H, W) int64: 0 background, k + 1 where object k is **visible**;
* ``amodal`` (K, H, W) bool: object k's whole pasted mask, also where something covers it;
* ``boxes`` (K, 4) float: the amodal box (x0, y0, x1, y1, inclusive), NaN when k is absent.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from services.objects.config import SynthConfig


@dataclass
class Crop:
    rgb: np.ndarray  # (h, w, 3) uint8
    mask: np.ndarray  # (h, w) bool
    centre: tuple[float, float]  # where its box centre was in the source frame (x, y)


@dataclass
class SceneSource:
    """What one training scene gives the generator."""

    background: np.ndarray  # (H, W, 3) uint8, the empty workspace
    objects: dict[str, Crop]
    occluders: list[Crop] = field(default_factory=list)  # hand or gripper


@dataclass
class Sample:
    rgb: np.ndarray
    semantic: np.ndarray
    amodal: np.ndarray
    boxes: np.ndarray


def crop_of(rgb: np.ndarray, mask: np.ndarray) -> Crop:
    ys, xs = np.nonzero(mask)
    x0, x1, y0, y1 = xs.min(), xs.max(), ys.min(), ys.max()
    return Crop(rgb[y0:y1 + 1, x0:x1 + 1].copy(), mask[y0:y1 + 1, x0:x1 + 1].copy(), ((x0 + x1) / 2, (y0 + y1) / 2))


def _affine(crop: Crop, cx: float, cy: float, scale: float, angle: float, flip: bool) -> np.ndarray:
    """2x3 map from crop pixels to canvas pixels: flip, rotate and scale about the crop's centre, then move to (cx, cy)."""
    h, w = crop.mask.shape
    M = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), angle, scale)
    if flip:
        F = np.array([[-1.0, 0.0, w - 1], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        M = M @ F
    M[:, 2] += [cx - (w - 1) / 2, cy - (h - 1) / 2]
    return M


def _warp(crop: Crop, M: np.ndarray, size: tuple[int, int], gain: float = 1.0, bias: float = 0.0):
    """The crop warped by ``M`` into a ``size`` (W, H) canvas, computed in its bounding window only:
    (rgb, mask, window slices) with ``mask`` False outside the canvas."""
    W, H = size
    h, w = crop.mask.shape
    corners = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], float) @ M.T
    x0, y0 = np.floor(corners.min(0)).astype(int) - 1
    x1, y1 = np.ceil(corners.max(0)).astype(int) + 2
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    if x1 <= x0 or y1 <= y0:
        return None
    Ml = M.copy()
    Ml[:, 2] -= [x0, y0]
    rgb = cv2.warpAffine(crop.rgb, Ml, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    m = cv2.warpAffine(crop.mask.astype(np.uint8), Ml, (x1 - x0, y1 - y0), flags=cv2.INTER_NEAREST, borderValue=0).astype(bool)
    if gain != 1.0 or bias != 0.0:
        rgb = np.clip(rgb.astype(np.float32) * gain + bias, 0, 255).astype(np.uint8)
    return rgb, m, np.s_[y0:y1, x0:x1]


def _paste(img: np.ndarray, sem: np.ndarray, warped, label: int, amodal: np.ndarray | None = None) -> bool:
    if warped is None:
        return False
    rgb, m, win = warped
    img[win][m] = rgb[m]
    sem[win][m] = label
    if amodal is not None:
        amodal[win] = m
    return bool(m.any())


def _distractor(rng: np.random.Generator, avoid_hues: Sequence[float]) -> Crop:
    s = int(rng.integers(8, 28))
    canvas = np.zeros((2 * s + 1, 2 * s + 1), np.uint8)
    kind = int(rng.integers(3))
    if kind == 0:
        cv2.ellipse(canvas, (s, s), (s, int(rng.integers(s // 2, s + 1))), float(rng.uniform(0, 180)), 0, 360, 1, -1)
    elif kind == 1:
        cv2.rectangle(canvas, (int(rng.integers(0, s // 2)), int(rng.integers(0, s // 2))), (2 * s - int(rng.integers(0, s // 2)), 2 * s - int(rng.integers(0, s // 2))), 1, -1)
    else:
        pts = (rng.uniform(0, 2 * s, size=(int(rng.integers(3, 7)), 2))).astype(np.int32)
        cv2.fillConvexPoly(canvas, cv2.convexHull(pts), 1)
    for _ in range(20):
        hue = float(rng.uniform(0, 180))
        if all(min(abs(hue - h), 180 - abs(hue - h)) > 12 for h in avoid_hues):
            break
    sat, val = float(rng.uniform(0, 255)), float(rng.uniform(30, 255))
    hsv = np.zeros((*canvas.shape, 3), np.uint8)
    hsv[..., 0], hsv[..., 1] = int(hue), int(sat)
    shade = np.linspace(0.75, 1.1, canvas.shape[0])[:, None] * np.ones(canvas.shape[1])
    hsv[..., 2] = np.clip(val * shade, 0, 255).astype(np.uint8)
    rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    return Crop(rgb, canvas.astype(bool), (s, s))


def _strip(crop: Crop, rng: np.random.Generator) -> Crop:
    """A narrow piece of an occluder crop (a finger of the hand, a finger of the gripper)."""
    h, w = crop.mask.shape
    sw = int(rng.integers(max(2, w // 12), max(3, w // 5) + 1))
    x = int(rng.integers(0, max(w - sw, 1)))
    mask = crop.mask[:, x:x + sw]
    rows = np.flatnonzero(mask.any(1))
    if rows.size < 4:
        return crop
    sl = np.s_[rows[0]:rows[-1] + 1, x:x + sw]
    return Crop(crop.rgb[sl].copy(), crop.mask[sl].copy(), crop.centre)


def dominant_hue(crop: Crop) -> float:
    hsv = cv2.cvtColor(crop.rgb, cv2.COLOR_RGB2HSV)
    sel = crop.mask & (hsv[..., 1] > 60)
    return float(np.median(hsv[..., 0][sel])) if sel.any() else -1000.0


class Generator:
    """Synthetic images over ``sources`` for the objects ``names`` (in model class order)."""

    def __init__(self, sources: Sequence[SceneSource], names: Sequence[str], cfg: SynthConfig = SynthConfig(), seed: int = 0):
        if not sources:
            raise ValueError("no training scenes")
        self.sources, self.names, self.cfg = list(sources), list(names), cfg
        self.rng = np.random.default_rng(seed)
        shapes = {s.background.shape for s in self.sources}
        if len(shapes) != 1:
            raise ValueError(f"training scenes have different image sizes: {sorted(shapes)}")
        self.H, self.W = self.sources[0].background.shape[:2]
        for n in self.names:
            if not any(n in s.objects for s in self.sources):
                raise ValueError(f"object {n!r} has no crop in any training scene")
        self.hues = [dominant_hue(c) for s in self.sources for c in s.objects.values()]

    def sample(self) -> Sample:
        rng, cfg, H, W = self.rng, self.cfg, self.H, self.W
        K = len(self.names)
        src = self.sources[int(rng.integers(len(self.sources)))]
        img = cv2.convertScaleAbs(src.background, alpha=float(rng.uniform(0.9, 1.1)), beta=float(rng.uniform(-10, 10)))
        sem = np.zeros((H, W), np.int64)
        amodal = np.zeros((K, H, W), bool)
        placed: list[tuple[float, float, float]] = []
        for k in rng.permutation(K):
            if rng.uniform() < cfg.p_drop:
                continue
            have = [s for s in self.sources if self.names[k] in s.objects]
            crop = (src if self.names[k] in src.objects and rng.uniform() < 0.7 else have[int(rng.integers(len(have)))]).objects[self.names[k]]
            size = float(max(crop.mask.shape))
            scale = float(rng.uniform(*cfg.scale))
            if placed and rng.uniform() < cfg.p_overlap:
                px, py, ps = placed[int(rng.integers(len(placed)))]
                ang = rng.uniform(0, 2 * np.pi)
                r = 0.5 * (ps + size * scale) * rng.uniform(0.45, 0.8)
                cx, cy = px + r * np.cos(ang), py + r * np.sin(ang)
            else:
                cx = crop.centre[0] + rng.uniform(-cfg.max_shift, cfg.max_shift) * W
                cy = crop.centre[1] + rng.uniform(-cfg.max_shift, cfg.max_shift) * H
            cx, cy = float(np.clip(cx, 0.05 * W, 0.95 * W)), float(np.clip(cy, 0.05 * H, 0.95 * H))
            M = _affine(crop, cx, cy, scale, float(rng.uniform(-cfg.max_rotation_deg, cfg.max_rotation_deg)), bool(rng.uniform() < cfg.flip))
            warped = _warp(crop, M, (W, H), float(rng.uniform(1 - cfg.intensity, 1 + cfg.intensity)), float(rng.uniform(-20, 20)))
            if _paste(img, sem, warped, k + 1, amodal[k]):
                placed.append((cx, cy, size * scale))
        for _ in range(int(rng.integers(cfg.distractors[0], cfg.distractors[1] + 1))):
            d = _distractor(rng, self.hues)
            if placed and rng.uniform() < 0.4:
                px, py, ps = placed[int(rng.integers(len(placed)))]
                cx, cy = px + rng.uniform(-0.7, 0.7) * ps, py + rng.uniform(-0.7, 0.7) * ps
            else:
                cx, cy = rng.uniform(0, W), rng.uniform(0, H)
            _paste(img, sem, _warp(d, _affine(d, float(cx), float(cy), 1.0, 0.0, False), (W, H)), 0)
        if src.occluders and placed and rng.uniform() < cfg.p_occluder:
            occ = src.occluders[int(rng.integers(len(src.occluders)))]
            if rng.uniform() < 0.4:
                occ = _strip(occ, rng)  # a finger-like piece across an object
            px, py, ps = placed[int(rng.integers(len(placed)))]
            oh, ow = occ.mask.shape
            ang = rng.uniform(0, 2 * np.pi)
            # the occluder's centre so that its edge reaches into the object by a fraction of it
            r = 0.5 * max(oh, ow) * float(rng.uniform(0.4, 0.9)) + 0.5 * ps * float(rng.uniform(-0.2, 0.6))
            M = _affine(occ, float(px + r * np.cos(ang)), float(py + r * np.sin(ang)), float(rng.uniform(0.8, 1.2)), float(rng.uniform(-40, 40)), bool(rng.uniform() < 0.5))
            _paste(img, sem, _warp(occ, M, (W, H), float(rng.uniform(0.85, 1.15))), 0)
        if rng.uniform() < 0.5:
            img, sem, amodal = img[:, ::-1], sem[:, ::-1], amodal[:, :, ::-1]
        boxes = np.full((K, 4), np.nan)
        for k in range(K):
            ys, xs = np.nonzero(amodal[k])
            if xs.size:
                boxes[k] = [xs.min(), ys.min(), xs.max(), ys.max()]
        return Sample(np.ascontiguousarray(img), np.ascontiguousarray(sem), np.ascontiguousarray(amodal), boxes)

    def crop(self, sample: Sample, size: int, p_object: float = 0.7) -> Sample:
        """A ``size`` x ``size`` window of ``sample`` (the whole of it where the image is smaller):
        with probability ``p_object`` around one of its objects (centre jittered by a quarter
        window), else anywhere. Training on windows makes a step cheaper and the objects a larger
        share of the pixels than of a whole frame; the network is fully convolutional, so it
        runs on whole frames at inference."""
        rng, H, W = self.rng, self.H, self.W
        h, w = min(size, H), min(size, W)
        present = [k for k in range(len(self.names)) if np.isfinite(sample.boxes[k, 0])]
        if present and rng.uniform() < p_object:
            x0, y0, x1, y1 = sample.boxes[present[int(rng.integers(len(present)))]]
            cx, cy = (x0 + x1) / 2 + rng.uniform(-0.25, 0.25) * w, (y0 + y1) / 2 + rng.uniform(-0.25, 0.25) * h
        else:
            cx, cy = rng.uniform(0, W), rng.uniform(0, H)
        x, y = int(np.clip(round(cx - w / 2), 0, W - w)), int(np.clip(round(cy - h / 2), 0, H - h))
        win = np.s_[y:y + h, x:x + w]
        amodal = np.ascontiguousarray(sample.amodal[:, y:y + h, x:x + w])
        boxes = np.full_like(sample.boxes, np.nan)
        for k in range(len(self.names)):
            ys, xs = np.nonzero(amodal[k])
            if xs.size:
                boxes[k] = [xs.min(), ys.min(), xs.max(), ys.max()]
        return Sample(np.ascontiguousarray(sample.rgb[win]), np.ascontiguousarray(sample.semantic[win]), amodal, boxes)

    def dataset(self, n: int) -> list[Sample]:
        return [self.sample() for _ in range(n)]
