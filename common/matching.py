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
    return match_descriptors(desc_demo[pixels[:, 0], pixels[:, 1]], desc_robot, mask_robot, max_distance)


def match_descriptors(query: np.ndarray, desc_robot: np.ndarray, mask_robot: np.ndarray,
                      max_distance: float = np.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`match_points` for descriptors already read, (m, D): the demonstration's points kept
    with their descriptors (the graph service samples them once per demonstration frame)."""
    query = np.asarray(query, np.float64).reshape(len(query), -1)
    m = len(query)
    cand = np.argwhere(np.asarray(mask_robot, bool))
    if m == 0 or len(cand) == 0:
        return np.zeros((m, 2), int), np.full(m, np.inf), np.zeros(m, bool)
    from scipy.spatial import cKDTree  # scipy changes warning filters at import: keep common light

    robot = desc_robot[cand[:, 0], cand[:, 1]].astype(np.float64)
    finite = np.all(np.isfinite(robot), axis=1)  # a cropped descriptor image is NaN off its box
    if not finite.any():
        return np.zeros((m, 2), int), np.full(m, np.inf), np.zeros(m, bool)
    cand, robot = cand[finite], robot[finite]
    dist, idx = cKDTree(robot).query(query, k=1)
    return cand[idx], dist, dist <= max_distance


# m: matched pairs within it agree on a rigid motion. Chosen by measurement (bench/descriptors.py --model
# on the seed-1 held-out views, not the reported seed-0 ones): within PCK@10 0.656 / 0.677 / 0.699 / 0.681
# at 5 / 10 / 20 / 30 mm, demonstration -> robot 0.921 / 0.887 / 0.944 / 0.954
RIGID_THRESHOLD = 0.02


def kabsch(A: np.ndarray, B: np.ndarray, weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid motion (R, t) with ``B ~ A @ R.T + t``, for (..., N, 3) point sets (batched
    over leading axes); ``weights`` (..., N) >= 0 (e.g. an inlier mask). A proper rotation (det +1)."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    w = np.ones(A.shape[:-1]) if weights is None else np.asarray(weights, float)
    sw = np.maximum(w.sum(-1, keepdims=True), 1e-12)[..., None]
    ca, cb = (w[..., None] * A).sum(-2, keepdims=True) / sw, (w[..., None] * B).sum(-2, keepdims=True) / sw
    H = np.swapaxes(w[..., None] * (A - ca), -1, -2) @ (B - cb)  # (..., 3, 3)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    D = np.broadcast_to(np.eye(3), H.shape).copy()
    D[..., 2, 2] = d  # -1 turns a reflection into the nearest rotation
    R = np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)
    t = cb[..., 0, :] - (R @ ca[..., 0, :, None])[..., 0]
    return R, t


def rigid_consensus(A: np.ndarray, B: np.ndarray, rng: np.random.Generator, threshold: float = RIGID_THRESHOLD,
                    hypotheses: int = 256, min_inliers: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The rigid motion most matched 3D pairs agree with (RANSAC): (R, t, inliers (N,) bool) with
    ``B[inliers] ~ A[inliers] @ R.T + t`` within ``threshold`` (m), or None with fewer than
    ``min_inliers`` agreeing pairs.

    A point on a rigid object moves with all the others, so one wrong descriptor match (a twin
    of a symmetric shape, a blank glaze) is outvoted by the rest: ``hypotheses`` motions from 3
    random pairs each (Kabsch), the one with most pairs within ``threshold`` wins, then it is refit
    to its inliers twice."""
    A, B = np.asarray(A, float).reshape(-1, 3), np.asarray(B, float).reshape(-1, 3)
    if A.shape != B.shape:
        raise ValueError(f"rigid consensus: {len(A)} points for {len(B)}")
    n = len(A)
    if n < max(3, min_inliers):
        return None
    pick = np.argsort(rng.random((hypotheses, n)), axis=1)[:, :3]  # 3 distinct pairs per hypothesis
    R, t = kabsch(A[pick], B[pick])
    err = np.linalg.norm(A[None] @ np.swapaxes(R, -1, -2) + t[:, None] - B[None], axis=2)  # (hypotheses, n)
    inl = err <= threshold
    best = int(np.argmax(inl.sum(1)))
    R, t, inliers = R[best], t[best], inl[best]
    if inliers.sum() < min_inliers:
        return None
    for _ in range(2):  # refit to the inliers; stop if the refit would lose its support
        R1, t1 = kabsch(A, B, inliers)
        now = np.linalg.norm(A @ R1.T + t1 - B, axis=1) <= threshold
        if now.sum() < min_inliers:
            break
        R, t, inliers = R1, t1, now
    return R, t, inliers
