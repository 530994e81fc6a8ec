"""When there is no picture of the empty table: the table top as a plane fitted to the depth.

For a single real RGB-D frame (the sample in ``../shared/data/real/rgbd``) no empty-workspace
frame exists. The table top is then found as the dominant plane (RANSAC over the valid depth
inside ``roi``, the image rectangle where the table top shows), and the foreground is every
pixel standing ``min_height_m``–``max_height_m`` above that plane whose foot (its point dropped
onto the plane) falls inside the table's image region. The "empty" colour image for the
synthetic backgrounds is the frame with that foreground inpainted (OpenCV Telea). Both are
approximations, label-free; a real empty picture is better.
"""

from __future__ import annotations

import cv2
import numpy as np

from common.messages import RGBDFrame
from common.pinhole import deproject, pixel_grid, project


def fit_plane(points: np.ndarray, tol: float = 0.01, iters: int = 300, seed: int = 0) -> tuple[np.ndarray, float, np.ndarray]:
    """(unit normal n, offset d, inlier mask) of the plane n.p + d = 0 with most points within ``tol``."""
    if len(points) < 3:
        raise ValueError("fewer than 3 valid depth points to fit the table plane")
    rng = np.random.default_rng(seed)
    best, best_n = None, -1
    sub = points[rng.choice(len(points), min(len(points), 20000), replace=False)]
    for _ in range(iters):
        a, b, c = sub[rng.choice(len(sub), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-9:
            continue
        n /= np.linalg.norm(n)
        k = int((np.abs(sub @ n - n @ a) < tol).sum())
        if k > best_n:
            best, best_n = (n, -float(n @ a)), k
    n, d = best
    inl = np.abs(points @ n + d) < tol
    c = points[inl].mean(0)
    n = np.linalg.svd(points[inl] - c)[2][-1]
    d = -float(n @ c)
    return n, d, np.abs(points @ n + d) < tol


def plane_foreground(frame: RGBDFrame, roi: tuple[int, int, int, int] | None = None, min_height_m: float = 0.012,
                     max_height_m: float = 0.6) -> tuple[np.ndarray, np.ndarray]:
    """(foreground mask, inpainted colour) of ``frame`` against its fitted table plane (camera frame)."""
    depth = frame.depth_m()
    K = frame.calibration.K
    H, W = depth.shape
    valid = depth > 0
    pts = deproject(pixel_grid(H, W), depth, K)  # (H, W, 3) camera frame
    x0, y0, x1, y1 = roi or (0, 0, W, H)
    sel = np.zeros_like(valid)
    sel[y0:y1, x0:x1] = True
    sel &= valid
    n, d, _ = fit_plane(pts[sel])
    if d < 0:  # normal towards the camera (the origin): heights above the table are positive
        n, d = -n, -d
    height = pts @ n + d
    table = sel & (np.abs(height) < 0.01)
    cnt, lab, stats, _ = cv2.connectedComponentsWithStats(table.astype(np.uint8), connectivity=8)
    if cnt < 2:
        raise ValueError("no table plane found in the region")
    table = lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    hull = cv2.convexHull(np.argwhere(table)[:, ::-1].astype(np.int32))
    region = np.zeros((H, W), np.uint8)
    cv2.fillConvexPoly(region, hull, 1)
    foot = pts - height[..., None] * n  # each point dropped onto the plane
    fuv, fz = project(foot, K)  # camera frame
    fuv = np.round(np.where((fz > 1e-6)[..., None], fuv, np.nan))
    fu, fv = fuv[..., 0], fuv[..., 1]
    inside = np.isfinite(fu) & np.isfinite(fv) & (fu >= 0) & (fu < W) & (fv >= 0) & (fv < H)
    on_table = np.zeros_like(inside)
    on_table[inside] = region[fv[inside].astype(int), fu[inside].astype(int)] > 0
    fg = valid & on_table & (height > min_height_m) & (height < max_height_m)
    fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)
    rgb = frame.color.data
    inpainted = cv2.inpaint(np.ascontiguousarray(rgb), cv2.dilate(fg.astype(np.uint8), np.ones((5, 5), np.uint8)), 5, cv2.INPAINT_TELEA)
    return fg, inpainted
