"""The shape-only ceiling: a perfect descriptor of an object's shape, folded by its symmetry."""

import numpy as np
import pytest

from services.descriptors import evaluate
from services.descriptors.evaluate import EvalFrame, Scores, score_pair, shape_descriptors


def _frames(scene_views):
    _views, frames, bodies, poses, _robot = scene_views
    return [EvalFrame(f.rgb, f.depth, f.K, f.T_table_camera, f.segmentation, bodies, poses) for f in frames]


def _ring_pck10(frames, use_shape_as_desc: bool = False) -> tuple[float, float]:
    s = Scores()
    for f in frames:
        f.shape = shape_descriptors(f, ["purple_ring", "yellow_octagon"])
        f.desc = f.shape if use_shape_as_desc else np.zeros(f.rgb.shape[:2] + (3,), np.float32)
    for i, j in ((0, 2), (0, 3), (1, 3)):  # views from far apart
        s.add(score_pair(frames[i], frames[j], "purple_ring", "purple_ring", np.random.default_rng(0), 80))
    x = s.summary()
    return x["pck10"], x["pck10_shape"]


@pytest.mark.unit
@pytest.mark.slow
def test_the_ceiling_is_below_one_for_a_symmetric_plain_object_and_one_without_its_symmetry(scene_views, monkeypatch):
    frames = _frames(scene_views)
    _, ceiling = _ring_pck10(frames)
    assert ceiling < 0.7  # 8-fold: a shape-only descriptor confuses the ring's sectors
    # mutation: no symmetry (the body-frame point itself, what print everywhere would give): the ceiling is 1
    monkeypatch.setitem(evaluate.SYMMETRY, "purple_ring", 1)
    _, full = _ring_pck10(frames)
    assert full >= 0.97


@pytest.mark.unit
@pytest.mark.slow
def test_a_descriptor_equal_to_the_shape_oracle_scores_the_ceiling(scene_views):
    pck10, ceiling = _ring_pck10(_frames(scene_views), use_shape_as_desc=True)
    assert pck10 == pytest.approx(ceiling)
    assert Scores().summary()["pck10_shape"] != Scores().summary()["pck10_shape"]  # NaN without queries


@pytest.mark.unit
@pytest.mark.slow
def test_an_object_without_a_known_symmetry_is_named(scene_views):
    f = _frames(scene_views)[0]
    f.bodies = {**f.bodies, "teapot": f.bodies["purple_ring"]}
    f.poses = {**f.poses, "teapot": f.poses["purple_ring"]}
    with pytest.raises(ValueError, match="teapot"):
        shape_descriptors(f, ["teapot"])


@pytest.mark.unit
def test_only_a_containers_outer_wall_is_its_print_and_scores_split_by_it():
    wall, inside, rim = [0.03, 0.0, 0.05], [0.026, 0.0, 0.05], [0.028, 0.0, 0.0995]
    assert evaluate.on_print("can", np.array([wall, inside, rim])).tolist() == [True, False, False]
    assert evaluate.on_print("mug", np.array([[0.0, 0.045, 0.04], [0.0, 0.041, 0.04]])).tolist() == [True, False]
    assert evaluate.on_print("purple_ring", np.zeros((3, 3))).all()  # the ring and the blocks are printed all over
    s = Scores(errors=[1.0, 20.0, 3.0], printed=[True, False, True], chance5=[0.1, 0.2, 0.3], chance10=[0.4, 0.5, 0.6],
               shape_errors=[2.0, 2.0, 30.0])
    on, off = s.where(True), s.where(False)
    assert on.errors == [1.0, 3.0] and on.chance10 == [0.4, 0.6] and on.shape_errors == [2.0, 30.0]
    assert off.errors == [20.0] and off.summary()["pck10"] == 0.0


def _decoys(f, rng, share: float = 0.4) -> None:
    """Give ``share`` of the ring's pixels in ``f`` another ring pixel's descriptor (a copy of ``f.desc``)."""
    ring = np.argwhere(f.segmentation == f.bodies["purple_ring"])
    bad = ring[rng.random(len(ring)) < share]
    f.desc = f.desc.copy()
    f.desc[bad[:, 0], bad[:, 1]] = f.desc[tuple(ring[rng.integers(len(ring), size=len(bad))].T)]


@pytest.mark.unit
@pytest.mark.slow
def test_rigid_consistency_puts_the_wrongly_matched_points_back(scene_views, monkeypatch):
    """A telling descriptor (the ring's body-frame point, no symmetry fold) with 40 % of A's ring
    pixels given another ring pixel's descriptor: those best matches land elsewhere on the ring,
    and the rigid motion the rest agree on puts them back (``evaluate.rigid_pixels``)."""
    monkeypatch.setitem(evaluate.SYMMETRY, "purple_ring", 1)
    frames = _frames(scene_views)
    rng = np.random.default_rng(5)
    for f in frames:
        f.desc = shape_descriptors(f, ["purple_ring", "yellow_octagon"])
    s = Scores()
    for i, j in ((0, 2), (0, 3), (1, 3)):
        a = frames[i]
        _decoys(a, rng)
        s.add(score_pair(a, frames[j], "purple_ring", "purple_ring", np.random.default_rng(0), 80))
    x = s.summary()
    assert 0.4 < x["pck10"] < 0.8  # the decoys' matches are off
    assert x["pck10_rigid"] >= 0.95 and x["pck5_rigid"] >= 0.9


@pytest.mark.unit
@pytest.mark.slow
def test_the_match_picture_draws_the_rigid_matches_green_where_best_matches_miss(scene_views, monkeypatch):
    monkeypatch.setitem(evaluate.SYMMETRY, "purple_ring", 1)
    a, b = (_frames(scene_views)[k] for k in (0, 2))
    for f in (a, b):
        f.desc = shape_descriptors(f, ["purple_ring"])
    _decoys(a, np.random.default_rng(6))
    red = lambda img: int(np.all(img == (230, 30, 30), axis=2).sum())  # noqa: E731 - the miss colour
    best = evaluate.draw_matches(a, b, ["purple_ring"], np.random.default_rng(0), n=20)
    rigid = evaluate.draw_matches(a, b, ["purple_ring"], np.random.default_rng(0), n=20, rigid=True)
    assert best.shape == rigid.shape == (2 * a.rgb.shape[0], 4 * a.rgb.shape[1], 3)
    assert red(best) > 0 and red(rigid) == 0
