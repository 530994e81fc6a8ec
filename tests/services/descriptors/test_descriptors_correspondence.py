"""Correspondences from depth and poses agree with the simulator's ground truth."""

import numpy as np
import pytest

from common.pinhole import project
from services.descriptors.correspondence import View, sample_pairs, warp
from services.sim import objects as obj


@pytest.mark.unit
@pytest.mark.slow
def test_warp_lands_where_ground_truth_projects(scene_views):
    views, frames, _bodies, poses, _ = scene_views
    a, b = views[0], views[1]
    # ground truth: the octagon's top-face centre and the ring's walls' top, projected into both views
    top = poses["yellow_octagon"][:3] + np.array([0, 0, obj.OCTAGON.height / 2])
    ring = poses["purple_ring"][:3] + np.array([obj.RING_HOLE + 0.012, 0, obj.RING.height / 2])
    for p in (top, ring):
        uv_a, _ = project(p[None], a.K, a.T)
        uv_b, _ = project(p[None], b.K, b.T)
        px_a = np.rint(uv_a[:, ::-1]).astype(int)
        got, ok = warp(px_a, a, b)
        assert ok.all()
        # the pixel A sees lies within half a pixel of p (rounding), so B's match is within ~1.5 px
        assert np.linalg.norm(got[0] - uv_b[0, ::-1]) < 1.6, (got, uv_b)


@pytest.mark.unit
@pytest.mark.slow
def test_sampled_matches_are_the_same_body_in_both_views(scene_views):
    views, frames, bodies, _poses, robot = scene_views
    rng = np.random.default_rng(0)
    for i, j in ((0, 1), (0, 2), (1, 2)):
        pairs = sample_pairs(views[i], views[j], rng, n_matches=200)
        assert pairs is not None and len(pairs.match_a) >= 50
        sa = frames[i].segmentation[pairs.match_a[:, 0], pairs.match_a[:, 1]]
        sb = frames[j].segmentation[pairs.match_b[:, 0], pairs.match_b[:, 1]]
        assert np.mean(sa == sb) > 0.97
        assert set(np.unique(sa)) <= {bodies["yellow_octagon"], bodies["purple_ring"]}  # no table, no gripper
        # non-matches on objects are at least 8 px from the true match, background ones are off the mask
        assert not views[j].mask[pairs.nonmatch_b_background[:, 0], pairs.nonmatch_b_background[:, 1]].any()
        assert len(pairs.nonmatch_a) == len(pairs.nonmatch_b_object) + len(pairs.nonmatch_b_background)


@pytest.mark.unit
@pytest.mark.slow
def test_the_mask_is_the_objects_not_the_table_or_the_gripper(scene_views):
    views, frames, bodies, _poses, robot = scene_views
    for v, f in zip(views, frames):
        objs = np.isin(f.segmentation, [bodies["yellow_octagon"], bodies["purple_ring"]])
        assert (v.mask & objs).sum() > 0.9 * v.mask.sum()  # mask pixels are objects
        assert (v.mask & objs).sum() > 0.7 * objs.sum()  # and most object pixels are in the mask (bottom edges are not)
        assert not (v.mask & (f.segmentation == robot)).any()


@pytest.mark.unit
def test_an_occluder_removes_the_match():
    """Mutation: B's depth says something stands in front of the point: no match."""
    rng = np.random.default_rng(1)
    h, w = 40, 50
    K = np.array([[50.0, 0, 25], [0, 50.0, 20], [0, 0, 1]])
    T = np.eye(4)
    depth = np.full((h, w), 1.0, np.float32)
    a = View(np.zeros((h, w, 3), np.uint8), depth, K, T, np.ones((h, w), bool))
    px = np.argwhere(np.ones((h, w), bool))[rng.choice(h * w, 50, replace=False)]
    got, ok = warp(px, a, a)
    assert ok.all() and (got == px).all()  # the same view maps every pixel onto itself
    near = View(a.rgb, depth * 0.9, K, T, a.mask)  # something 10 cm nearer in B
    assert not warp(px, a, near)[1].any()
    holes = View(a.rgb, np.zeros_like(depth), K, T, a.mask)  # B's depth invalid (0)
    assert not warp(px, a, holes)[1].any()
    no_depth = View(a.rgb, np.zeros_like(depth), K, T, a.mask)  # A's depth invalid: nothing to lift
    assert not warp(px, no_depth, a)[1].any()
