"""Motion-saliency attention (paper 3.2) and the demonstration resampled to the episode.

An anchor is any object in motion in the demonstration at t; when none moves (the hand is
still reaching), the closest-in-the-future moving object. After the last motion (the hand
retreats, nothing moves any more) the paper says nothing; here the anchor stays the object
that moved last, so the final arrangement is still held. Motion is the speed of the track
after Savitzky-Golay smoothing (``common.smoothing``), above ``GraphConfig.motion_threshold``; runs of moving
frames shorter than ``min_motion_frames`` count as detector jitter. The track ends are
padded with their edge value (``mode="nearest"``): a polynomial extrapolated at the ends
would turn jitter into speed.

Tracks are (T_D, n_objects, 3) table-frame centroids, NaN where the object was not seen;
gaps are bridged linearly for the smoothing only (and held at the ends, the last known
location), never in the positions the cost compares.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from common.graph.config import GraphConfig
from common.graph.nodes import DEMO_HAND, GraphFrame, GraphLayout, ObjectNode
from common.smoothing import savgol_track


def _smoothed(tracks: np.ndarray, stamps: np.ndarray, config: GraphConfig) -> tuple[np.ndarray, np.ndarray]:
    """(positions, velocities), each (T_D, n, 3), of the smoothed tracks (``common.smoothing``, gaps
    bridged and ends held); NaN for an object never seen."""
    tracks = np.asarray(tracks, float)
    if tracks.ndim != 3 or tracks.shape[2] != 3:
        raise ValueError(f"tracks must be (T, n_objects, 3), got shape {tracks.shape}")
    return savgol_track(tracks, stamps, config.savgol_window_s, config.savgol_order, "hold")


def speeds(tracks: np.ndarray, stamps: np.ndarray, config: GraphConfig = GraphConfig()) -> np.ndarray:
    """(T_D, n) speed (m/s) of each smoothed track; 0 for an object never seen."""
    _, v = _smoothed(tracks, stamps, config)
    return np.nan_to_num(np.linalg.norm(v, axis=2), nan=0.0)


def _drop_short_runs(moving: np.ndarray, n: int, pos: np.ndarray | None = None, distance: float = 0.0) -> np.ndarray:
    """Runs of True shorter than ``n`` frames, or over which ``pos`` (T, n_obj, 3) travels less
    than ``distance`` end to end, set False."""
    out = moving.copy()
    for j in range(moving.shape[1]):
        col, t = moving[:, j], 0
        while t < len(col):
            if col[t]:
                e = t
                while e < len(col) and col[e]:
                    e += 1
                short = e - t < n
                if not short and pos is not None and distance > 0:
                    short = bool(np.linalg.norm(pos[e - 1, j] - pos[t, j]) < distance)
                if short:
                    out[t:e, j] = False
                t = e
            else:
                t += 1
    return out


def moving(tracks: np.ndarray, stamps: np.ndarray, config: GraphConfig = GraphConfig()) -> np.ndarray:
    """(T_D, n) bool: object j in motion at frame t (smoothed speed above the threshold, in a run
    of at least ``min_motion_frames`` frames that travels at least ``min_motion_distance``)."""
    pos, v = _smoothed(tracks, stamps, config)
    sp = np.nan_to_num(np.linalg.norm(v, axis=2), nan=0.0)
    return _drop_short_runs(sp > config.motion_threshold, config.min_motion_frames, pos, config.min_motion_distance)


def anchors(tracks: np.ndarray, stamps: np.ndarray, config: GraphConfig = GraphConfig(),
            names: tuple[str, ...] | None = None) -> np.ndarray:
    """(T_D, n) bool anchor mask: the moving objects, else the closest-in-the-future mover, else
    the last mover. ValueError when no object ever moves (no anchor, no graph). With
    ``config.anchor == "fixed"`` (an ablation): the mover whose smoothed track travels farthest,
    at every frame."""
    m = moving(tracks, stamps, config)
    if not m.any():
        what = f" ({', '.join(names)})" if names else ""
        raise ValueError(f"no demonstration object{what} moves faster than motion_threshold="
                         f"{config.motion_threshold} m/s: attention has no anchor")
    T, n = m.shape
    if config.anchor == "fixed":
        pos, _ = _smoothed(tracks, stamps, config)
        step = np.nan_to_num(np.linalg.norm(np.diff(pos, axis=0), axis=2), nan=0.0)  # (T-1, n)
        travel = np.where(m.any(axis=0), step.sum(axis=0), -1.0)  # only objects that move at all
        out = np.zeros((T, n), bool)
        out[:, int(np.argmax(travel))] = True
        return out
    out = m.copy()
    frames = np.flatnonzero(m.any(axis=1))
    for t in range(T):
        if m[t].any():
            continue
        later = frames[frames > t]
        k = later[0] if later.size else frames[frames < t][-1]
        out[t] = m[k]
    return out


def active_blocks(layout: GraphLayout, anchor_row: np.ndarray) -> np.ndarray:
    """(n_blocks,) bool: which blocks of ``layout`` are attended when the objects marked in
    ``anchor_row`` ((n_objects,) bool, layout.objects order) are anchors. An edge between two
    anchors is counted once, in the block of the anchor that comes first in ``layout.anchors``."""
    now = {o for o, a in zip(layout.objects, np.asarray(anchor_row, bool)) if a}
    rank = {a: i for i, a in enumerate(layout.anchors)}
    out = np.zeros(len(layout.blocks), bool)
    for i, b in enumerate(layout.blocks):
        if b.anchor not in now:
            continue
        if b.kind == "object" and b.node in now and rank.get(b.node, 1 << 30) < rank[b.anchor]:
            continue
        out[i] = True
    return out


@dataclass(frozen=True)
class DemoPlan:
    """The demonstration resampled to the episode: per step the objects, the hand and the anchors.

    ``objects`` (T, n, 3) and ``hand`` (T, 3, 3) (thumb tip, index tip, wrist) hold NaN where
    missing; ``anchors`` (T, n) bool.
    """

    names: tuple[str, ...]
    objects: np.ndarray
    hand: np.ndarray
    anchors: np.ndarray

    def anchor_order(self) -> tuple[str, ...]:
        """Anchors in order of first appearance."""
        first = {}
        for t, row in enumerate(self.anchors):
            for j in np.flatnonzero(row):
                first.setdefault(self.names[j], t)
        return tuple(sorted(first, key=lambda k: (first[k], self.names.index(k))))


def plan(names: tuple[str, ...], tracks: np.ndarray, hand: np.ndarray, stamps: np.ndarray, T: int,
         config: GraphConfig = GraphConfig(), anchor_mask: np.ndarray | None = None) -> DemoPlan:
    """Attention on the full-rate demonstration (or its ``anchor_mask``, (T_D, n), when attention has
    already run on the unsmoothed tracks), then everything resampled to ``T`` steps: step k
    sits at demo time ``stamps[0] + k / (T - 1) * duration``; positions linearly interpolated
    (NaN if a neighbouring frame misses the node), anchors from the nearest frame."""
    tracks, hand, stamps = np.asarray(tracks, float), np.asarray(hand, float), np.asarray(stamps, float)
    if tracks.shape[1] != len(names):
        raise ValueError(f"{len(names)} object names for {tracks.shape[1]} tracks")
    if hand.shape != (tracks.shape[0], 3, 3):
        raise ValueError(f"hand must be ({tracks.shape[0]}, 3, 3) (thumb, index, wrist), got {hand.shape}")
    if T < 1:
        raise ValueError(f"episode length {T}: must be at least 1")
    a = anchors(tracks, stamps, config, names) if anchor_mask is None else np.asarray(anchor_mask, bool)
    if a.shape != tracks.shape[:2]:
        raise ValueError(f"anchor_mask must be {tracks.shape[:2]}, got {a.shape}")
    q = stamps[0] + (np.arange(T) / max(T - 1, 1)) * (stamps[-1] - stamps[0])
    hi = np.clip(np.searchsorted(stamps, q, side="right"), 1, len(stamps) - 1) if len(stamps) > 1 else np.zeros(T, int)
    lo = np.maximum(hi - 1, 0)
    span = np.where(stamps[hi] > stamps[lo], stamps[hi] - stamps[lo], 1.0)
    f = np.clip((q - stamps[lo]) / span, 0.0, 1.0)

    def interp(x: np.ndarray) -> np.ndarray:
        fx = f.reshape((-1,) + (1,) * (x.ndim - 1))
        y = (1 - fx) * x[lo] + fx * x[hi]
        exact = np.isclose(f, 0.0).reshape(fx.shape)  # on a frame: its value, whatever the next holds
        return np.where(exact, x[lo], np.where(np.isclose(f, 1.0).reshape(fx.shape), x[hi], y))

    nearest = np.where(f < 0.5, lo, hi)
    return DemoPlan(tuple(names), interp(tracks), interp(hand), a[nearest])


def layout_rotation(demo_start: Mapping[str, np.ndarray], robot_start: Mapping[str, np.ndarray],
                    pivot: str) -> float:
    """The turn about the vertical (rad) that best lays the demonstration's start arrangement of
    objects onto the robot scene's: the 2D least-squares rotation (Kabsch about z) between the
    offsets ``x_o - x_pivot`` of the objects present on both sides at the start. It is what makes
    the graph's anchor-relative offsets rotation-aware: the demonstration's offsets are expressed
    in the frame of its own object layout, mapped onto the robot scene's layout (perception at
    t = 0 only: no goal, no success check). 0 when fewer than two objects are shared."""
    if pivot not in demo_start or pivot not in robot_start:
        raise ValueError(f"layout rotation: pivot {pivot!r} missing (demo has {sorted(demo_start)}, "
                         f"robot has {sorted(robot_start)})")
    pd, pr = np.asarray(demo_start[pivot], float)[:2], np.asarray(robot_start[pivot], float)[:2]
    dot = cross = 0.0
    for n in demo_start:
        if n == pivot or n not in robot_start:
            continue
        a = np.asarray(demo_start[n], float)[:2] - pd
        b = np.asarray(robot_start[n], float)[:2] - pr
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            continue
        dot += float(a @ b)
        cross += float(a[0] * b[1] - a[1] * b[0])
    return float(np.arctan2(cross, dot)) if (dot or cross) else 0.0


def rotation_z(angle: float) -> np.ndarray:
    """(3, 3) rotation about the vertical by ``angle`` (rad)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def register_plan(plan: DemoPlan, robot_start: Mapping[str, np.ndarray]) -> tuple[DemoPlan, float]:
    """The demonstration plan turned about z (around its first anchor's start position) onto the
    robot scene's start arrangement (:func:`layout_rotation`), so that its anchor-relative
    offsets - the graph cost's targets - are expressed in the robot scene's layout frame.
    ``robot_start`` maps object names to the robot side's positions at reset (from perception).
    Returns the turned plan and the angle (rad). Offsets keep their lengths; anchors are unchanged."""
    order = plan.anchor_order()
    pivot = order[0] if order else plan.names[0]
    start = {}
    for k, n in enumerate(plan.names):  # each object's first finite position in the demonstration
        ok = np.flatnonzero(np.all(np.isfinite(plan.objects[:, k]), axis=1))
        if ok.size:
            start[n] = plan.objects[ok[0], k]
    if pivot not in start:
        raise ValueError(f"register plan: the demonstration never sees its anchor {pivot!r}")
    ang = layout_rotation(start, robot_start, pivot)
    R, c = rotation_z(ang), start[pivot].copy()

    def turn(x: np.ndarray) -> np.ndarray:
        return (x - c) @ R.T + c

    return DemoPlan(plan.names, turn(plan.objects), turn(plan.hand), plan.anchors.copy()), ang


def demo_frame(p: DemoPlan, t: int) -> GraphFrame:
    """The demonstration graph of plan step ``t`` (nodes missing there left out)."""
    objs = {n: ObjectNode(n, p.objects[t, j]) for j, n in enumerate(p.names) if np.all(np.isfinite(p.objects[t, j]))}
    hand = {n: p.hand[t, k] for k, n in enumerate(DEMO_HAND) if np.all(np.isfinite(p.hand[t, k]))}
    return GraphFrame("demo", objs, hand)
