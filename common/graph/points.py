"""Point nodes (paper 3.1): sample on the demonstration's anchor mask, match by descriptors
inside the robot-side mask of the same object, lift to 3D, and the point feature phi.

Descriptor images are (H, W, D) float arrays (the descriptors service's dense output); masks
are (H, W) bool; depth is (H, W) metres along the optical axis; intrinsics K is 3x3; the
optional ``T_table_camera`` (4x4) maps camera coordinates (x right, y down, z forward, the
OpenCV convention) into the table frame. Sampled and matched pixels are (row, col) index
pairs, as the descriptor matching takes them; they are lifted to 3D with ``common.pinhole``
as (u, v) = (col, row). Pure numpy, no I/O.

phi, the point feature (paper 3.3, dim 1): the mean over matched pairs of the anchor-relative
distance ``|(p_D - a_D) - (p_I - a_I)|``, i.e. the mean of Eq. 1's point edges, so that
translating a whole scene leaves it unchanged and the point weight does not scale with N.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from common.matching import RIGID_THRESHOLD, match_points, rigid_consensus  # shared with the descriptors service
from common.pinhole import lift


@dataclass(frozen=True)
class PointSettings:
    """How point nodes are sampled and matched (``matched_points``). Not yet a setting of any run: the
    graph service has no point nodes on the bus (bench/graph.py times them)."""

    n_points: int = field(default=20, metadata={
        "help": "point nodes sampled per step on the demonstration's anchor-object mask"})
    match_max_distance: float = field(default=math.inf, metadata={
        "help": "a point match whose descriptor distance exceeds this is dropped (inf: keep all)"})
    rigid_threshold: float = field(default=RIGID_THRESHOLD, metadata={
        "help": "point matches vote on their object's rigid motion, pairs within this (m) agreeing, and the "
                "robot points follow it (a wrong match is outvoted); 0: the best matches as they are (e.g. "
                "another instance of the object on the robot side, which is no rigid motion)"})

    def __post_init__(self) -> None:
        if self.n_points < 1:
            raise ValueError(f"n_points {self.n_points}: must be at least 1")
        if not self.match_max_distance > 0:
            raise ValueError(f"match_max_distance {self.match_max_distance}: must be positive (inf: no limit)")
        if not (math.isfinite(self.rigid_threshold) and self.rigid_threshold >= 0):
            raise ValueError(f"rigid_threshold {self.rigid_threshold}: must be a distance >= 0 (m; 0: off)")


def sample_mask_points(mask: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(m, 2) integer pixels (row, col), m = min(n, mask pixels), drawn without replacement."""
    mask = np.asarray(mask, bool)
    if mask.ndim != 2:
        raise ValueError(f"mask must be (H, W), got shape {mask.shape}")
    rc = np.argwhere(mask)
    if len(rc) == 0:
        return np.zeros((0, 2), int)
    return rc[rng.choice(len(rc), size=min(n, len(rc)), replace=False)]


def point_feature(demo_points: np.ndarray, demo_anchor: np.ndarray, robot_points: np.ndarray,
                  robot_anchor: np.ndarray) -> float:
    """phi: mean of ``|(p_D - a_D) - (p_I - a_I)|`` over the row-matched pairs; NaN with no pair."""
    D, I = np.asarray(demo_points, float).reshape(-1, 3), np.asarray(robot_points, float).reshape(-1, 3)
    if D.shape != I.shape:
        raise ValueError(f"point pairs: {len(D)} demonstration points for {len(I)} robot points")
    if len(D) == 0:
        return float("nan")
    d = (D - np.asarray(demo_anchor, float)) - (I - np.asarray(robot_anchor, float))
    return float(np.mean(np.linalg.norm(d, axis=1)))


def matched_points(desc_demo, mask_demo, depth_demo, K_demo, T_demo, desc_robot, mask_robot, depth_robot,
                   K_robot, T_robot, n: int, rng: np.random.Generator, max_distance: float = np.inf,
                   rigid_threshold: float = RIGID_THRESHOLD) -> tuple[np.ndarray, np.ndarray]:
    """The whole chain for one object at one step: (demo points (m, 3), robot points (m, 3)) in the
    table frame, only pairs with a match and valid depth on both sides.

    ``rigid_threshold`` > 0 (m): the pairs vote on the one rigid motion of the object
    (``common.matching.rigid_consensus``, pairs within the threshold agree) and every robot point
    becomes its demo point moved by it, so a wrong best match (a symmetric twin, a blank surface)
    no longer enters phi; with too few agreeing pairs the best matches stay. For the same object
    instance on both sides (a rigid body; ``PointSettings.rigid_threshold``); 0 keeps the best
    matches as they are."""
    pix_d = sample_mask_points(mask_demo, n, rng)
    pix_i, _, keep = match_points(desc_demo, pix_d, desc_robot, mask_robot, max_distance)
    P_d, ok_d = lift(pix_d[:, ::-1], depth_demo, K_demo, T_demo)  # (row, col) -> (u, v)
    P_i, ok_i = lift(pix_i[:, ::-1], depth_robot, K_robot, T_robot)
    ok = keep & ok_d & ok_i
    P_d, P_i = P_d[ok], P_i[ok]
    if rigid_threshold > 0:
        fit = rigid_consensus(P_d, P_i, rng, rigid_threshold)
        if fit is not None:
            R, t, _ = fit
            P_i = P_d @ R.T + t
    return P_d, P_i
