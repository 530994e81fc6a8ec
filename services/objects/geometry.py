"""From a mask and a depth image to a 3D centroid in the table frame (metric, with the frame's calibration).

:func:`centroid` takes the valid depth inside the mask (0 is invalid), its median, the mean
pixel of those pixels, and deprojects that pixel at that depth into the table frame with ``K``
and the camera's pose (``common.pinhole``; metres, not the authors' ``(u - cx) / fx`` without
depth). A camera sees an object's near surface, not its centre: ``depth_offset`` (metres along
the optical axis) adds the distance from the visible surface to the centre. It is measured
without labels at training (:func:`surface_offsets`): in the training scenes the objects rest
on the table (z = 0 in the table frame), so an object's centre is taken as the middle of its
3D points' horizontal extent at half its top height.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from common.messages import RGBDFrame
from common.pinhole import deproject, project


def centroid(mask: np.ndarray, depth_m: np.ndarray, K: np.ndarray, pose: np.ndarray, depth_offset: float = 0.0,
             min_valid: int = 5) -> np.ndarray | None:
    """Table-frame centroid of the object under ``mask``; None with fewer than ``min_valid`` valid depths."""
    ys, xs = np.nonzero(mask & (depth_m > 0))
    if xs.size < min_valid:
        return None
    z = float(np.median(depth_m[ys, xs])) + depth_offset
    return deproject(np.array([xs.mean(), ys.mean()]), z, K, pose)


def mask_points(frame: RGBDFrame, mask: np.ndarray) -> np.ndarray:
    """(N, 3) table-frame points of the valid depth pixels under ``mask``."""
    d = frame.depth_m()
    ys, xs = np.nonzero(mask & (d > 0))
    c = frame.calibration
    return deproject(np.stack([xs, ys], axis=-1), d[ys, xs], c.K, c.pose)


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
            z_centre = float(project(centre, c.K, c.pose)[1])
            got[p.name].append(z_centre - float(np.median(d[p.mask & (d > 0)])))
    return {n: float(np.mean(v)) if v else 0.0 for n, v in got.items()}
