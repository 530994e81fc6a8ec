"""The keypoint network of the simulated hand: a coarse pass over the whole image, a fine one on a crop.

Both passes are the same small encoder-decoder (:class:`HeatmapNet`) that outputs one heatmap
per keypoint at half its input resolution. The coarse pass sees the whole frame resized to
``coarse_w x coarse_h`` and finds the hand; the fine pass sees a square crop around the coarse
keypoints resized to ``fine_size`` and places them precisely. A heatmap's peak is the keypoint's
confidence; the location is refined to sub-cell precision by a weighted mean over the 3x3
cells around the peak.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from services.hands.data import KEYPOINTS


@dataclass(frozen=True)
class NetSettings:
    keypoints: tuple[str, ...] = KEYPOINTS
    coarse_w: int = 96
    coarse_h: int = 72
    fine_size: int = 64
    width: int = 16  # channels of the first stage; later stages 1.5x, 2x, 3x
    sigma: float = 1.0  # target Gaussian, in heatmap cells

    def __post_init__(self) -> None:
        object.__setattr__(self, "keypoints", tuple(self.keypoints))
        for name in ("coarse_w", "coarse_h", "fine_size"):
            if getattr(self, name) % 8:
                raise ValueError(f"{name} {getattr(self, name)}: must be a multiple of 8")


def _conv(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, dilation, dilation=dilation, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class HeatmapNet(nn.Module):
    """(B, cin, H, W) -> (B, K, H/2, W/2) heatmaps (sigmoid) and, with ``dz``, (B, K, H/2, W/2) depth
    residuals (metres) and (B,) the thumb-index aperture (metres, from the pooled deepest features). Channels 0-2 are RGB in [0, 1]; a 4th is relative depth (see :func:`depth_channel`)."""

    def __init__(self, k: int, w: int, cin: int = 3, dz: bool = False) -> None:
        super().__init__()
        self.k, self.dz = k, dz
        c1, c2, c3 = w, w * 3 // 2, w * 2
        self.stem = nn.Sequential(_conv(cin, c1, 2), _conv(c1, c1))  # 1/2
        self.down1 = nn.Sequential(_conv(c1, c2, 2), _conv(c2, c2))  # 1/4
        self.down2 = nn.Sequential(_conv(c2, c3, 2), _conv(c3, c3, dilation=2), _conv(c3, c3, dilation=2))  # 1/8
        self.lat2 = nn.Conv2d(c3, c2, 1)
        self.up1 = _conv(c2, c2)
        self.lat1 = nn.Conv2d(c2, c1, 1)
        self.up0 = _conv(c1, c1)
        self.head = nn.Conv2d(c1, k * (2 if dz else 1), 1)
        self.aperture = nn.Sequential(nn.Linear(2 * c3, c3), nn.ReLU(inplace=True), nn.Linear(c3, 1)) if dz else None
        with torch.no_grad():
            self.head.bias[:k] = -4.0  # start near an empty heatmap
            self.head.bias[k:] = 0.0
        self.register_buffer("mean", torch.tensor([0.5, 0.5, 0.5] + [0.0] * (cin - 3)).view(1, cin, 1, 1))
        self.register_buffer("gain", torch.tensor([4.0, 4.0, 4.0] + [1.0] * (cin - 3)).view(1, cin, 1, 1))

    def forward(self, x: torch.Tensor):
        x = (x - self.mean) * self.gain
        f1 = self.stem(x)
        f2 = self.down1(f1)
        f3 = self.down2(f2)
        u2 = self.up1(f2 + F.interpolate(self.lat2(f3), size=f2.shape[-2:], mode="nearest"))
        u1 = self.up0(f1 + F.interpolate(self.lat1(u2), size=f1.shape[-2:], mode="bilinear", align_corners=False))
        out = self.head(u1)
        if not self.dz:
            return torch.sigmoid(out)
        pooled = torch.cat([f3.mean((2, 3)), f3.amax((2, 3))], 1)
        ap = AP_MIN + (AP_MAX - AP_MIN) * torch.sigmoid(self.aperture(pooled)[:, 0])
        return torch.sigmoid(out[:, :self.k]), out[:, self.k:] * DZ_SCALE, ap


DZ_SCALE = 0.05  # the dz head's unit output, metres
AP_MIN, AP_MAX = 0.0, 0.12  # range of the aperture head (metres)
DEPTH_SCALE = 0.1  # relative depth channel: metres per unit


def depth_channel(depth: np.ndarray, z_ref: float) -> np.ndarray:
    """Depth (H, W) metres -> (H, W) float32 (depth - z_ref) / DEPTH_SCALE clipped to +-3; holes (0) -> 0."""
    d = np.where(depth > 0, np.clip((depth - z_ref) / DEPTH_SCALE, -3.0, 3.0), 0.0)
    return d.astype(np.float32)


class HandKeypointNet(nn.Module):
    """The coarse and the fine pass, saved together as one model file."""

    def __init__(self, settings: NetSettings) -> None:
        super().__init__()
        self.settings = settings
        k = len(settings.keypoints)
        self.coarse = HeatmapNet(k, settings.width)
        self.fine = HeatmapNet(k, settings.width, cin=4, dz=True)


# --------------------------------------------------------------------------- geometry helpers


def crop_box(uv: np.ndarray, min_size: float = 40.0, scale: float = 1.6, margin: float = 16.0) -> tuple[float, float, float]:
    """Square crop (centre x, centre y, side) around keypoints ``uv`` (K, 2)."""
    lo, hi = uv.min(0), uv.max(0)
    c = (lo + hi) / 2
    side = max(min_size, scale * float(np.max(hi - lo)) + margin)
    return float(c[0]), float(c[1]), side


def crop_affine(cx: float, cy: float, side: float, out: int) -> np.ndarray:
    """2x3 affine taking image pixels to crop pixels (pixel centres at integers)."""
    s = out / side
    return np.array([[s, 0.0, (out - 1) / 2 - s * cx], [0.0, s, (out - 1) / 2 - s * cy]])


def to_tensor(img: np.ndarray, depth: np.ndarray | None = None) -> torch.Tensor:
    """(H, W, 3) or (B, H, W, 3) uint8 [+ (H, W) / (B, H, W) depth channel] -> (B, C, H, W) float."""
    a = torch.from_numpy(np.ascontiguousarray(img))
    if a.ndim == 3:
        a = a[None]
    a = a.permute(0, 3, 1, 2).float().div_(255.0)
    if depth is not None:
        d = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))
        d = d.reshape(a.shape[0], 1, *a.shape[2:])
        a = torch.cat([a, d], 1)
    return a


def decode(heat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, h, w) heatmaps -> (K, 2) sub-cell peak locations (cell units) and (K,) peak values.

    Sub-cell: a parabola through the log of the peak and its two neighbours, per axis (exact
    for a Gaussian peak).
    """
    k, h, w = heat.shape
    flat = heat.reshape(k, -1)
    idx = flat.argmax(1)
    conf = flat[np.arange(k), idx]
    ys, xs = np.divmod(idx, w)
    out = np.stack([xs, ys], 1).astype(np.float64)
    logh = np.log(np.clip(heat.astype(np.float64), 1e-6, None))
    for i in range(k):
        y, x = ys[i], xs[i]
        for axis, inner in enumerate((0 < x < w - 1, 0 < y < h - 1)):
            if not inner:
                continue
            if axis == 0:
                a, b, cc = logh[i, y, x - 1], logh[i, y, x], logh[i, y, x + 1]
            else:
                a, b, cc = logh[i, y - 1, x], logh[i, y, x], logh[i, y + 1, x]
            den = a - 2 * b + cc
            if den < -1e-9:
                out[i, axis] += float(np.clip(0.5 * (a - cc) / den, -0.5, 0.5))
    return out, conf.astype(np.float64)


def heat_to_input(xy_cell: np.ndarray) -> np.ndarray:
    """Heatmap cell coordinates -> input pixel coordinates (the heatmap is at half resolution)."""
    return xy_cell * 2.0 + 0.5


def input_to_heat(xy_in: np.ndarray) -> np.ndarray:
    return (xy_in - 0.5) / 2.0


def gaussian_targets(xy_cell: np.ndarray, amp: np.ndarray, h: int, w: int, sigma: float) -> np.ndarray:
    """(B, K, 2) cell coordinates, (B, K) amplitudes -> (B, K, h, w) Gaussian heatmaps."""
    gy, gx = np.mgrid[0:h, 0:w].astype(np.float32)
    dx = gx[None, None] - xy_cell[..., 0, None, None]
    dy = gy[None, None] - xy_cell[..., 1, None, None]
    return (amp[..., None, None] * np.exp(-(dx * dx + dy * dy) / (2 * sigma * sigma))).astype(np.float32)


@dataclass
class Detection2D:
    """Keypoints of one frame in its pixels, with confidences."""

    uv: np.ndarray  # (K, 2)
    conf: np.ndarray  # (K,)
    dz: np.ndarray | None = None  # (K,) metres from the surface seen at uv to the keypoint (optical axis)
    aperture: float = float("nan")  # thumb-index tip distance (m) the network reads off the crop


class Detector:
    """Run the two passes on one RGB frame (any size; resized to 320 wide internally)."""

    def __init__(self, net: HandKeypointNet, threads: int = 0) -> None:
        self.net = net.eval()
        self.s = net.settings
        if threads:
            torch.set_num_threads(threads)

    @torch.inference_mode()
    def __call__(self, rgb: np.ndarray, depth: np.ndarray) -> Detection2D:
        s = self.s
        h, w = rgb.shape[:2]
        small = cv2.resize(rgb, (s.coarse_w, s.coarse_h), interpolation=cv2.INTER_AREA)
        heat = self.net.coarse(to_tensor(small))[0].numpy()
        xy, _ = decode(heat)
        scale = np.array([w / s.coarse_w, h / s.coarse_h])
        uv0 = (heat_to_input(xy) + 0.5) * scale - 0.5
        cx, cy, side = crop_box(uv0)
        A = crop_affine(cx, cy, side, s.fine_size)
        crop, dcrop = fine_input(rgb, depth, A, s.fine_size)
        heat, dzmap, ap = self.net.fine(to_tensor(crop, dcrop))
        heat, dzmap, ap = heat[0].numpy(), dzmap[0].numpy(), float(ap[0])
        xy, conf = decode(heat)
        pc = heat_to_input(xy)
        Ainv = cv2.invertAffineTransform(A)
        uv = pc @ Ainv[:, :2].T + Ainv[:, 2]
        return Detection2D(uv, conf, read_dz(heat, dzmap, xy), ap)


def fine_input(rgb: np.ndarray, depth: np.ndarray, A: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The fine pass's crop: RGB (bilinear) and the relative depth channel (nearest; holes stay 0)."""
    crop = cv2.warpAffine(rgb, A, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    d = cv2.warpAffine(np.ascontiguousarray(depth, np.float32), A, (size, size), flags=cv2.INTER_NEAREST,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    valid = d[size // 4:3 * size // 4, size // 4:3 * size // 4]
    valid = valid[valid > 0]
    z_ref = float(np.median(valid)) if valid.size else float(np.median(d[d > 0])) if np.any(d > 0) else 0.0
    return crop, depth_channel(d, z_ref)


def read_dz(heat: np.ndarray, dzmap: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Heatmap-weighted mean of the dz map over the 3x3 cells at each peak."""
    k, h, w = heat.shape
    out = np.zeros(k)
    for i in range(k):
        x, y = int(round(xy[i, 0])), int(round(xy[i, 1]))
        sl = (slice(max(y - 1, 0), y + 2), slice(max(x - 1, 0), x + 2))
        wgt = heat[i][sl]
        out[i] = float((wgt * dzmap[i][sl]).sum() / max(wgt.sum(), 1e-9))
    return out
