"""Matching dense descriptors between two images: the one place the graph (point nodes) and the
descriptors service (its evaluation and best matches) both use, so neither imports the other."""

from __future__ import annotations

import numpy as np


def match_points(desc_demo: np.ndarray, pixels: np.ndarray, desc_robot: np.ndarray, mask_robot: np.ndarray,
                 max_distance: float = np.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest robot-side descriptor inside ``mask_robot`` for each demo pixel.

    Returns (robot pixels (m, 2), descriptor distances (m,), keep (m,) bool: a match exists
    within ``max_distance``). With an empty robot mask nothing is kept.
    """
    desc_demo, desc_robot = np.asarray(desc_demo), np.asarray(desc_robot)  # no copy: only sampled pixels are read
    if desc_demo.ndim != 3 or desc_robot.ndim != 3 or desc_demo.shape[2] != desc_robot.shape[2]:
        raise ValueError(f"descriptor images must be (H, W, D) with the same D, got {desc_demo.shape} "
                         f"and {desc_robot.shape}")
    mask_robot = np.asarray(mask_robot, bool)
    if mask_robot.shape != desc_robot.shape[:2]:
        raise ValueError(f"robot mask {mask_robot.shape} does not fit its descriptor image {desc_robot.shape[:2]}")
    pixels = np.asarray(pixels, int).reshape(-1, 2)
    m = len(pixels)
    cand = np.argwhere(mask_robot)
    if m == 0 or len(cand) == 0:
        return np.zeros((m, 2), int), np.full(m, np.inf), np.zeros(m, bool)
    from scipy.spatial import cKDTree  # scipy changes warning filters at import: keep common light

    query = desc_demo[pixels[:, 0], pixels[:, 1]].astype(np.float64)
    dist, idx = cKDTree(desc_robot[cand[:, 0], cand[:, 1]].astype(np.float64)).query(query, k=1)
    return cand[idx], dist, dist <= max_distance
