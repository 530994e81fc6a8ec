import numpy as np
import pytest

from common.graph.points import match_points, matched_points, point_feature, sample_mask_points
from common.pinhole import lift, project
from services.sim.camera import intrinsics, look_at

pytestmark = pytest.mark.unit


def _scene(shift=(0, 0)):
    """A 40x60 descriptor image: a textured object (distinct descriptors per pixel) on a flat background."""
    H, W = 40, 60
    desc = np.zeros((H, W, 4))
    mask = np.zeros((H, W), bool)
    r0, c0 = 10 + shift[0], 20 + shift[1]
    mask[r0:r0 + 12, c0:c0 + 15] = True
    rr, cc = np.mgrid[0:12, 0:15]
    desc[r0:r0 + 12, c0:c0 + 15] = np.stack([rr / 12, cc / 15, np.sin(rr), np.cos(cc)], axis=-1)
    return desc, mask


def test_sampling_stays_on_the_mask_and_is_resampled():
    _, mask = _scene()
    rng = np.random.default_rng(0)
    a, b = sample_mask_points(mask, 20, rng), sample_mask_points(mask, 20, rng)
    assert a.shape == (20, 2) and mask[a[:, 0], a[:, 1]].all() and len({tuple(x) for x in a}) == 20
    assert not np.array_equal(a, b)
    assert sample_mask_points(np.zeros((4, 4), bool), 5, rng).shape == (0, 2)


def test_matching_finds_the_same_object_point_inside_the_robot_mask():
    dd, md = _scene()
    dr, mr = _scene(shift=(5, -7))
    pix = sample_mask_points(md, 20, np.random.default_rng(1))
    got, dist, keep = match_points(dd, pix, dr, mr)
    np.testing.assert_array_equal(got, pix + [5, -7])
    assert keep.all() and np.allclose(dist, 0)
    # a decoy with the same descriptors outside the robot mask is never matched
    dr2 = dr.copy()
    dr2[0:12, 40:55] = dd[10:22, 20:35]
    got2, _, _ = match_points(dd, pix, dr2, mr)
    np.testing.assert_array_equal(got2, got)
    _, _, none = match_points(dd, pix, dr, np.zeros_like(mr))
    assert not none.any()
    _, _, far = match_points(dd, pix, dr + 1.0 * mr[..., None], mr, max_distance=0.5)
    assert not far.any()


def test_lifting_inverts_the_camera_projection():
    K = intrinsics(64, 48, 60.0)
    T = look_at([0.5, 0.3, 0.6], [0.0, 0.0, 0.0])
    rng = np.random.default_rng(2)
    P = rng.uniform(-0.1, 0.1, (10, 3))
    uv, z = project(P, K, T)
    pix = np.round(uv[:, ::-1]).astype(int)  # (row, col), as the point chain samples them
    depth = np.zeros((48, 64))
    depth[pix[:, 0], pix[:, 1]] = z
    Q, ok = lift(pix[:, ::-1], depth, K, T)  # lifted as (u, v), as matched_points does
    assert ok.all()
    uv2, z2 = project(Q, K, T)  # the lifted point lies on the pixel's ray at the pixel's depth
    np.testing.assert_allclose(uv2[:, ::-1], pix, atol=1e-9)
    np.testing.assert_allclose(z2, z, atol=1e-12)
    depth[pix[0, 0], pix[0, 1]] = 0.0
    assert not lift(pix[:, ::-1], depth, K, T)[1][0]


def test_point_feature_is_the_mean_anchor_relative_pair_distance():
    rng = np.random.default_rng(3)
    D = rng.standard_normal((20, 3))
    a = np.zeros(3)
    assert point_feature(D, a, D + 5.0, a + 5.0) == pytest.approx(0.0)  # translation: 0
    I = D.copy()
    I[:, 2] += 0.02
    assert point_feature(D, a, I, a) == pytest.approx(0.02)
    assert np.isnan(point_feature(np.zeros((0, 3)), a, np.zeros((0, 3)), a))
    with pytest.raises(ValueError, match="points for"):
        point_feature(D, a, D[:3], a)


def test_the_whole_point_chain_on_two_views():
    dd, md = _scene()
    dr, mr = _scene(shift=(3, 4))
    K = np.array([[50.0, 0, 30], [0, 50.0, 20], [0, 0, 1]])
    depth = np.full((40, 60), 1.0)
    Pd, Pi = matched_points(dd, md, depth, K, None, dr, mr, depth, K, None, 20, np.random.default_rng(4))
    assert Pd.shape == Pi.shape == (20, 3)
    np.testing.assert_allclose(Pi - Pd, np.tile([4 / 50, 3 / 50, 0.0], (20, 1)), atol=1e-12)


def test_rigid_consistency_replaces_wrong_matches_by_the_agreed_motion():
    dd, md = _scene()
    dr, mr = _scene(shift=(3, 4))
    dr = dr.copy()
    dr[13:16, 24:30] = dr[19:22, 32:38]  # a patch of the robot's object repeats another patch: a decoy
    dr[19:22, 32:38] += 5.0  # and the original patch no longer matches itself
    K = np.array([[50.0, 0, 30], [0, 50.0, 20], [0, 0, 1]])
    depth = np.full((40, 60), 1.0)
    shift = np.tile([4 / 50, 3 / 50, 0.0], (60, 1))
    args = (dd, md, depth, K, None, dr, mr, depth, K, None, 60)
    Pd, Pi = matched_points(*args, np.random.default_rng(4), rigid_threshold=0.0)
    off = np.linalg.norm(Pi - Pd - shift, axis=1) > 1e-9
    assert 0 < off.sum() < 20  # some best matches went to the decoy
    Pd2, Pi2 = matched_points(*args, np.random.default_rng(4), rigid_threshold=0.005)
    np.testing.assert_array_equal(Pd2, Pd)
    np.testing.assert_allclose(Pi2 - Pd2, shift, atol=1e-9)  # every point moved by the one motion
