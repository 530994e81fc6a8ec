"""From pixel keypoints to table-frame 3D: depth read-out, deprojection, smoothing, occlusion.

Depth at a keypoint (:func:`keypoint_depth`): depth 0 is invalid (a hole) and never used. The
valid depths in a small window around the pixel are read; a hole-only window grows (up to
``max_win``) until it finds valid depth, which fills the hole. A fingertip's window often mixes
the finger with what it touches or hovers over (the table, the block it pinches): those lie
*behind* the finger as the camera sees it, so only the nearest cluster counts - values within
``band`` of the window's 10th percentile - and its median is the keypoint's depth.

The surface the camera sees is the near side of the finger or palm, or whatever hides the
keypoint (the index finger in front of the thumb, the block it pinches), while the keypoint is
inside or behind it: a per-keypoint offset along the optical axis (``offsets``) is added before
deprojection (``common.pinhole``). The simulated hand's network predicts it per frame from the
RGB-D crop (its ``dz`` head, trained on the renders' true depths); for MediaPipe it is 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.signal import savgol_filter

from common.pinhole import deproject


def keypoint_depth(depth: np.ndarray, u: float, v: float, win: int = 5, band: float = 0.015,
                   max_win: int = 21) -> float:
    """Foreground median depth (m) in a ``win`` x ``win`` window at (u, v); NaN if none is valid."""
    h, w = depth.shape
    iu, iv = int(round(u)), int(round(v))
    if not (0 <= iu < w and 0 <= iv < h):
        return float("nan")
    r = win // 2
    while True:
        patch = depth[max(iv - r, 0):iv + r + 1, max(iu - r, 0):iu + r + 1]
        vals = patch[np.isfinite(patch) & (patch > 0)]
        if vals.size or 2 * r + 1 >= max_win:
            break
        r += 2
    if not vals.size:
        return float("nan")
    near = np.percentile(vals, 10)
    return float(np.median(vals[vals <= near + band]))


def lift(uv: np.ndarray, depth: np.ndarray, K: np.ndarray, T_table_camera: np.ndarray,
         offsets: np.ndarray | None = None, win: int = 5, band: float = 0.015) -> np.ndarray:
    """Keypoints (K, 2) -> table-frame (K, 3); rows without valid depth are NaN."""
    z = np.array([keypoint_depth(depth, u, v, win, band) for u, v in uv])
    if offsets is not None:
        z = z + np.asarray(offsets, float)
    return deproject(np.asarray(uv, float).reshape(-1, 2), z, K, T_table_camera)


def smooth_track(xyz: np.ndarray, valid: np.ndarray | None = None, window: int = 5, order: int = 2) -> np.ndarray:
    """Savitzky-Golay over a recorded demonstration: (T, K, 3) -> (T, K, 3).

    Invalid steps (``valid`` False or NaN) are filled by linear interpolation over time first
    (held at the ends); a keypoint never seen stays NaN.
    """
    x = np.array(xyz, float)
    t_len = len(x)
    ok = np.all(np.isfinite(x), axis=-1) if valid is None else (np.asarray(valid, bool) & np.all(np.isfinite(x), axis=-1))
    for k in range(x.shape[1]):
        good = np.flatnonzero(ok[:, k])
        if not good.size:
            x[:, k] = np.nan
            continue
        for c in range(3):
            x[:, k, c] = np.interp(np.arange(t_len), good, x[good, k, c])
    win = min(window, t_len if t_len % 2 else t_len - 1)
    seen = np.all(np.isfinite(x), axis=(0, 2))
    if win <= order or not seen.any():
        return x
    x[:, seen] = savgol_filter(x[:, seen], win, order, axis=0, mode="interp")
    return x


@dataclass
class LiveTrack:
    """Causal smoothing of one keypoint for live use, holding the last known location on occlusion.

    Exponential smoothing with factor ``alpha`` (1: none); a jump longer than ``reset_m``
    restarts the filter at the new measurement (a fast move should not lag). ``update`` with
    None (not detected, or no depth) keeps the last location and marks it ``stale``.
    """

    alpha: float = 0.6
    reset_m: float = 0.08
    value: np.ndarray | None = None
    stale: bool = True
    missed: int = 0

    def update(self, xyz: np.ndarray | None) -> tuple[np.ndarray | None, bool]:
        if xyz is None or not np.all(np.isfinite(xyz)):
            self.stale = True
            self.missed += 1
            return self.value, True
        xyz = np.asarray(xyz, float)
        if self.value is None or np.linalg.norm(xyz - self.value) > self.reset_m:
            self.value = xyz.copy()
        else:
            self.value = self.alpha * xyz + (1 - self.alpha) * self.value
        self.stale, self.missed = False, 0
        return self.value, False


@dataclass
class LiveHand:
    """One :class:`LiveTrack` per keypoint."""

    names: tuple[str, ...]
    alpha: float = 0.6
    tracks: dict[str, LiveTrack] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.tracks = {n: LiveTrack(self.alpha) for n in self.names}

    def update(self, xyz: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(K, 3) measurements, (K,) usable -> (K, 3) smoothed (NaN if never seen), (K,) stale."""
        out = np.full((len(self.names), 3), np.nan)
        stale = np.ones(len(self.names), bool)
        for k, n in enumerate(self.names):
            v, s = self.tracks[n].update(xyz[k] if ok[k] else None)
            if v is not None:
                out[k] = v
            stale[k] = s
        return out, stale
