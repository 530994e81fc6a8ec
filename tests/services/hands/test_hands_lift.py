"""Lifting keypoints with depth: a known plane, holes, the fingertip over what it touches, smoothing."""

from __future__ import annotations

import numpy as np
import pytest

from common.pinhole import project
from services.hands.lift import LiveTrack, keypoint_depth, lift, smooth_track
from services.sim.camera import intrinsics, look_at

pytestmark = pytest.mark.unit

K = intrinsics(320, 240, 50.0)
T = look_at((0.38, 0.14, 0.38), (-0.03, 0.0, 0.03))


def plane_depth(z_table: float = 0.0) -> np.ndarray:
    """Depth image of the horizontal plane z = z_table seen by camera (K, T)."""
    v, u = np.mgrid[0:240, 0:320].astype(float)
    rays = np.linalg.solve(K, np.stack([u.ravel(), v.ravel(), np.ones(u.size)]))  # camera frame, z = 1
    d_table = T[:3, :3] @ rays  # ray directions in the table frame
    s = (z_table - T[2, 3]) / d_table[2]  # ray length to the plane, per unit camera z
    return s.reshape(240, 320).astype(np.float32)


def test_lift_onto_a_known_plane():
    depth = plane_depth(0.02)
    pts = np.array([[0.0, 0.0, 0.02], [0.1, -0.05, 0.02], [-0.12, 0.08, 0.02]])
    uv, _ = project(pts, K, T)
    got = lift(uv, depth, K, T)
    assert np.abs(got - pts).max() < 2e-3  # a 5x5 median on a slanted plane: within 2 mm
    # the wrong pose (another camera) puts them far off: the pose is really used
    T2 = look_at((0.0, -0.5, 0.4), (0.0, 0.0, 0.03))
    assert np.abs(lift(uv, depth, K, T2) - pts).max() > 0.05


def test_holes_are_filled_and_never_read_as_zero():
    depth = plane_depth(0.0)
    uv, _ = project(np.array([[0.0, 0.0, 0.0]]), K, T)
    u, v = (int(round(x)) for x in uv[0])
    truth = keypoint_depth(depth, u, v)
    depth[v - 4:v + 5, u - 4:u + 5] = 0.0  # a 9x9 hole: the 5x5 window sees only zeros
    got = keypoint_depth(depth, u, v)
    assert np.isfinite(got) and abs(got - truth) < 0.02  # from the ring around the hole, near side
    assert np.isnan(keypoint_depth(np.zeros((240, 320), np.float32), u, v))
    assert np.isnan(keypoint_depth(depth, -5, 10))  # outside the image


def test_fingertip_depth_is_the_near_cluster_not_what_it_touches():
    depth = np.full((240, 320), 0.60, np.float32)  # the table behind
    depth[100:103, 150:153] = 0.50  # a thin fingertip: 9 of the 25 window pixels
    z = keypoint_depth(depth, 151, 101)
    assert z == pytest.approx(0.50, abs=1e-6)
    # a plain median over the window would read the table
    assert float(np.median(depth[99:104, 149:154])) == pytest.approx(0.60)


def test_offsets_move_along_the_optical_axis():
    depth = plane_depth(0.0)
    uv, _ = project(np.array([[0.0, 0.0, 0.0]]), K, T)
    a = lift(uv, depth, K, T)[0]
    b = lift(uv, depth, K, T, offsets=np.array([0.01]))[0]
    ray = (b - a) / np.linalg.norm(b - a)
    cam_to_pt = (a - T[:3, 3]) / np.linalg.norm(a - T[:3, 3])
    assert np.allclose(ray, cam_to_pt, atol=1e-6)


def test_savgol_fills_gaps_and_smooths():
    t = np.arange(31)
    truth = np.stack([0.01 * t, 0.002 * t, np.full_like(t, 0.05, dtype=float)], 1)[:, None, :]
    noisy = truth + np.random.default_rng(1).normal(0, 0.004, truth.shape)
    valid = np.ones((31, 1), bool)
    valid[10:13] = False
    noisy[10:13] = 9.0  # garbage where invalid: must not leak
    out = smooth_track(noisy, valid, window=7, order=2)
    assert np.abs(out - truth).max() < 0.01
    assert np.median(np.abs(out - truth)) < np.median(np.abs(noisy[valid[:, 0]] - truth[valid[:, 0]]))
    assert np.isnan(smooth_track(np.full((5, 1, 3), np.nan))).all()  # never seen: stays unknown


def test_live_track_holds_last_location_flagged_on_occlusion():
    tr = LiveTrack(alpha=0.5)
    assert tr.update(None) == (None, True)
    v, stale = tr.update(np.array([0.0, 0.0, 0.1]))
    assert not stale and np.allclose(v, [0, 0, 0.1])
    v, stale = tr.update(np.array([0.0, 0.02, 0.1]))
    assert np.allclose(v, [0, 0.01, 0.1])  # causal smoothing
    v, stale = tr.update(None)
    assert stale and np.allclose(v, [0, 0.01, 0.1]) and tr.missed == 1
    v, stale = tr.update(np.array([0.3, 0.0, 0.1]))  # a jump restarts the filter, no lag
    assert not stale and np.allclose(v, [0.3, 0.0, 0.1])
