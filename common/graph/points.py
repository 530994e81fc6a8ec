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

from common.matching import RIGID_THRESHOLD, match_descriptors, match_points, rigid_consensus  # shared with the descriptors service
from common.pinhole import lift


@dataclass(frozen=True)
class PointSettings:
    """How point nodes are sampled and matched: the graph service's (``veg graph``, ``veg imitate``) and
    ``matched_points``'."""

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


# --------------------------------------------------------------------------- live point nodes (the graph service)


@dataclass(frozen=True)
class FramePoints:
    """One demonstration frame's point nodes on one object: table-frame points (n, 3) and their descriptors (n, D)."""

    points: np.ndarray
    desc: np.ndarray


def sample_demo_points(views: dict, names: tuple[str, ...], n: int, seed: int = 0) -> list[dict[str, FramePoints]]:
    """Per demonstration frame, per object seen with a mask: ``n`` pixels drawn on its mask (valid depth),
    lifted to the table frame, with their descriptors. ``views`` is ``DemoGraph.views`` of a learned
    parse (``descriptors`` (T, H, W, D), ``depth``, ``masks`` (T, n, H, W), ``K``, ``pose``)."""
    for k in ("descriptors", "depth", "masks", "K", "pose"):
        if k not in views:
            raise ValueError(f"point nodes: the demonstration has no {k!r} views (parse it with learned perception "
                             "and the descriptors service: veg demo parse --descriptors-model M.pt)")
    rng = np.random.default_rng(seed)
    out = []
    for t in range(len(views["depth"])):
        depth, row = views["depth"][t], {}
        for j, name in enumerate(names):
            mask = views["masks"][t, j] & (depth > 0)
            pix = sample_mask_points(mask, n, rng)
            if len(pix) == 0:
                continue
            P, ok = lift(pix[:, ::-1], depth, views["K"][t], views["pose"][t])
            d = np.asarray(views["descriptors"][t][pix[:, 0], pix[:, 1]], np.float32)
            ok &= np.all(np.isfinite(d), axis=1)
            if ok.any():
                row[name] = FramePoints(P[ok], d[ok])
        out.append(row)
    return out


def turn_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def live_point_feature(demo: FramePoints, demo_anchor: np.ndarray, turn: float, desc_robot: np.ndarray, mask_robot: np.ndarray,
                       depth_robot: np.ndarray, K_robot: np.ndarray, T_robot: np.ndarray, robot_anchor: np.ndarray,
                       settings: PointSettings, rng: np.random.Generator, origin=(0, 0)) -> tuple[float, int]:
    """phi of one anchor at one robot step, and the number of point pairs it rests on.

    The demonstration's points (kept with their descriptors) are matched in the robot frame's
    descriptor image inside the anchor's mask, lifted with the robot's depth, made rigidly
    consistent (``settings.rigid_threshold``), and compared anchor-relative: the demonstration's
    offsets turned by the registration's ``turn`` (rad about the vertical: the plan was turned
    onto the robot scene, its frames were not), so an object that sits as the demonstration's,
    turned with the scene, reads 0. NaN with no pair. ``desc_robot`` may cover a box of the frame
    whose top-left pixel is ``origin`` (row, col; the descriptors service's crop)."""
    r0, c0 = (int(v) for v in origin)
    h, w = desc_robot.shape[:2]
    pix, _, keep = match_descriptors(demo.desc, desc_robot, np.asarray(mask_robot, bool)[r0:r0 + h, c0:c0 + w],
                                     settings.match_max_distance)
    pix = pix + np.array([r0, c0])
    P_i, ok = lift(pix[:, ::-1], depth_robot, K_robot, T_robot)
    ok &= keep
    P_d, P_i = demo.points[ok], P_i[ok]
    if len(P_d) == 0:
        return float("nan"), 0
    if settings.rigid_threshold > 0:
        fit = rigid_consensus(P_d, P_i, rng, settings.rigid_threshold)
        if fit is not None:
            R, t, _ = fit
            P_i = P_d @ R.T + t
    offsets = (P_d - np.asarray(demo_anchor, float)) @ turn_z(turn).T
    return point_feature(offsets, np.zeros(3), P_i, robot_anchor), int(len(P_d))
