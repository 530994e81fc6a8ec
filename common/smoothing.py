"""One track smoother: Savitzky-Golay over time per node, with gaps bridged for the filter.

Object tracks and hand keypoints from perception are (T, ..., 3) table-frame positions, NaN where a
node was not seen. :func:`savgol_track` smooths each node's track with ``scipy.signal.savgol_filter``
(ends padded with their edge value, ``mode="nearest"``: a polynomial extrapolated at the ends would
turn jitter into speed) and returns positions and velocities. Gaps are bridged linearly for the
filter; ``outside`` says what happens before a node's first and after its last sighting: ``"hold"``
(the first/last known location, as attention reads motion) or ``"nan"`` (unknown, as the
demonstration graph stores its tracks).
"""

from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter

OUTSIDE = ("hold", "nan")


def window_frames(window_s: float, order: int, dt: float, T: int) -> int:
    """The Savitzky-Golay window in frames: odd, above the order, at most the track length."""
    w = max(int(round(window_s / dt)), order + 1)
    w += 1 - w % 2
    return min(w, T if T % 2 else T - 1)


def savgol_track(track: np.ndarray, stamps: np.ndarray, window_s: float, order: int,
                 outside: str = "hold") -> tuple[np.ndarray, np.ndarray]:
    """(positions, velocities (m/s)), each shaped like ``track`` (T, ..., 3), of every node's smoothed
    track; a node never seen (``"nan"``: seen in fewer than 2 frames) stays as it is, with NaN velocity."""
    if outside not in OUTSIDE:
        raise ValueError(f"outside {outside!r}: expected one of {', '.join(OUTSIDE)}")
    x = np.asarray(track, float)
    stamps = np.asarray(stamps, float)
    T = x.shape[0] if x.ndim else 0
    if x.ndim < 2 or x.shape[-1] != 3:
        raise ValueError(f"track must be (T, ..., 3) positions, got shape {x.shape}")
    if stamps.shape != (T,) or (T > 1 and not np.all(np.diff(stamps) > 0)):
        raise ValueError(f"stamps must be ({T},) strictly increasing seconds")
    flat = x.reshape(T, -1, 3)
    pos, vel = flat.copy(), np.full(flat.shape, np.nan)
    if T < 2:
        vel[np.isfinite(flat)] = 0.0
        return pos.reshape(x.shape), vel.reshape(x.shape)
    dt = float(np.median(np.diff(stamps)))
    t = np.arange(T)
    need = 1 if outside == "hold" else 2  # one sighting held is a still node; bridging needs two
    for j in range(flat.shape[1]):
        ok = np.all(np.isfinite(flat[:, j]), axis=1)
        if ok.sum() < need:
            continue
        lo, hi = (0, T - 1) if outside == "hold" else tuple(np.flatnonzero(ok)[[0, -1]])
        seg = np.stack([np.interp(t[lo:hi + 1], t[ok], flat[ok, j, k]) for k in range(3)], axis=1)
        w = window_frames(window_s, order, dt, len(seg))
        if w > order:
            p = savgol_filter(seg, w, order, axis=0, mode="nearest")
            v = savgol_filter(seg, w, order, deriv=1, delta=dt, axis=0, mode="nearest")
        else:
            p, v = seg, np.gradient(seg, dt, axis=0)
        pos[lo:hi + 1, j], vel[lo:hi + 1, j] = p, v
    return pos.reshape(x.shape), vel.reshape(x.shape)
