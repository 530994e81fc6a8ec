"""From a mask and a depth image to a 3D centroid in the table frame (metric, with the frame's calibration).

:func:`centroid` takes the valid depth inside the mask (0 is invalid), its median, the mean
pixel of those pixels, and deprojects that pixel at that depth with ``K`` (metres, not the
authors' ``(u - cx) / fx`` without depth), then moves it to the table frame with the camera's
pose. A camera sees an object's near surface, not its centre: ``depth_offset`` (metres along
the optical axis) adds the distance from the visible surface to the centre. It is measured
without labels at training (:func:`surface_offsets`): in the training scenes the objects rest
on the table (z = 0 in the table frame), so an object's centre is taken as the middle of its
3D points' horizontal extent at half its top height.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from common.messages import RGBDFrame


def deproject(u: np.ndarray, v: np.ndarray, z: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points (OpenCV axes) of pixels (u, v) at depths z (metres)."""
    return np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=-1)


def to_table(points_cam: np.ndarray, pose: np.ndarray) -> np.ndarray:
    return points_cam @ pose[:3, :3].T + pose[:3, 3]


def centroid(mask: np.ndarray, depth_m: np.ndarray, K: np.ndarray, pose: np.ndarray, depth_offset: float = 0.0,
             min_valid: int = 5) -> np.ndarray | None:
    """Table-frame centroid of the object under ``mask``; None with fewer than ``min_valid`` valid depths."""
    ys, xs = np.nonzero(mask & (depth_m > 0))
    if xs.size < min_valid:
        return None
    z = float(np.median(depth_m[ys, xs])) + depth_offset
    p = deproject(np.array([xs.mean()]), np.array([ys.mean()]), np.array([z]), K)
    return to_table(p, pose)[0]


def mask_points(frame: RGBDFrame, mask: np.ndarray) -> np.ndarray:
    """(N, 3) table-frame points of the valid depth pixels under ``mask``."""
    d = frame.depth_m()
    ys, xs = np.nonzero(mask & (d > 0))
    c = frame.calibration
    return to_table(deproject(xs.astype(float), ys.astype(float), d[ys, xs].astype(float), c.K), c.pose)


def resting_centre(points: np.ndarray) -> np.ndarray:
    """Centre of an object resting on the table from its visible 3D points (robust extent)."""
    lo, hi = np.percentile(points, 2, axis=0), np.percentile(points, 98, axis=0)
    return np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, max(hi[2], 0.0) / 2])


def surface_offsets(scenes: Sequence[tuple[RGBDFrame, Sequence]], names: Sequence[str]) -> dict[str, float]:
    """Per object, the mean over training scenes of (centre depth - median mask depth) along the optical axis."""
    got: dict[str, list[float]] = {n: [] for n in names}
    for frame, props in scenes:
        c = frame.calibration
        d = frame.depth_m()
        for p in props:
            pts = mask_points(frame, p.mask)
            if len(pts) < 5 or p.name not in got:
                continue
            centre = resting_centre(pts)
            cam = np.linalg.inv(c.pose)
            z_centre = float((cam[:3, :3] @ centre + cam[:3, 3])[2])
            got[p.name].append(z_centre - float(np.median(d[p.mask & (d > 0)])))
    return {n: float(np.mean(v)) if v else 0.0 for n, v in got.items()}
