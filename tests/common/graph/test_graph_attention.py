import numpy as np
import pytest

from tests.helpers.graph_scenes import NAMES, STAMPS, layout, push_demo
from common.graph.attention import active_blocks, anchors, moving, plan, speeds
from common.graph.config import GraphConfig

pytestmark = pytest.mark.unit


def test_attention_picks_the_moving_object():
    tracks, _ = push_demo(jitter=0.002)
    a = anchors(tracks, STAMPS)
    m = moving(tracks, STAMPS)
    assert m[18:27, 0].all() and not m[:, 1].any()  # the block moves, the ring never
    assert a[18:27, 0].all() and not a[18:27, 1].any()


def test_attention_picks_the_object_about_to_move_while_the_hand_reaches():
    # 60 frames at 10 Hz: the block moves in frames 15-25, the ring in 40-50, nothing else
    T = 60
    stamps = np.arange(T) * 0.1
    tracks = np.tile([[-0.1, 0.0, 0.02], [0.15, 0.0, 0.01]], (T, 1, 1))
    tracks[:, 0, 0] += 0.1 * np.clip((np.arange(T) - 15) / 10, 0, 1)
    tracks[:, 1, 1] += 0.1 * np.clip((np.arange(T) - 40) / 10, 0, 1)
    tracks += 0.001 * np.random.default_rng(1).standard_normal(tracks.shape)
    a, m = anchors(tracks, stamps), moving(tracks, stamps)
    assert not m[:10].any() and m[17:24, 0].all()
    assert a[:10, 0].all() and not a[:10, 1].any()  # reaching: the block, next to move, is the anchor
    assert not m[30:35].any()
    assert a[30:35, 1].all() and not a[30:35, 0].any()  # between the two motions: the ring, next
    assert m[42:49, 1].all() and a[42:49, 1].all() and not a[42:49, 0].any()
    assert a[-1, 1] and not a[-1, 0]  # after the last motion: the last mover


def test_the_fixed_anchor_ablation_anchors_every_frame_on_the_object_that_travels_farthest():
    T = 60  # the block moves 10 cm in frames 15-25, the ring 5 cm in 40-50
    stamps = np.arange(T) * 0.1
    tracks = np.tile([[-0.1, 0.0, 0.02], [0.15, 0.0, 0.01]], (T, 1, 1))
    tracks[:, 0, 0] += 0.1 * np.clip((np.arange(T) - 15) / 10, 0, 1)
    tracks[:, 1, 1] += 0.05 * np.clip((np.arange(T) - 40) / 10, 0, 1)
    a = anchors(tracks, stamps, GraphConfig(anchor="fixed"))
    assert a[:, 0].all() and not a[:, 1].any()
    assert anchors(tracks, stamps)[42:49, 1].all()  # motion saliency: the ring while it moves
    with pytest.raises(ValueError, match="anchor 'none'"):
        GraphConfig(anchor="none")


def test_detector_jitter_is_not_motion():
    rng = np.random.default_rng(0)
    still = np.tile([0.1, 0.0, 0.02], (40, 2, 1)) + 0.002 * rng.standard_normal((40, 2, 3))
    raw = np.linalg.norm(np.diff(still, axis=0), axis=2) / 0.1
    assert raw.max() > GraphConfig().motion_threshold  # unsmoothed, the jitter would count
    assert not moving(still, STAMPS).any()
    with pytest.raises(ValueError, match="no demonstration object .*block, ring.* moves"):
        anchors(still, STAMPS, names=NAMES)


def test_jitter_runs_that_go_nowhere_are_not_motion_at_the_default_threshold():
    """The default threshold (1 cm/s) sits below the simulated demonstrator's 2 cm/s push; 2 mm
    detector jitter at 10 Hz smooths to speeds around it, so runs over which the smoothed track
    travels less than min_motion_distance are jitter. Without that rule the same jitter counts."""
    cfg, no_rule = GraphConfig(), GraphConfig(min_motion_distance=0.0)
    assert cfg.motion_threshold == 0.01 and cfg.min_motion_distance == 0.01
    hits = 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        still = np.tile([0.1, 0.0, 0.02], (40, 2, 1)) + 0.002 * rng.standard_normal((40, 2, 3))
        assert not moving(still, STAMPS, cfg).any()
        hits += moving(still, STAMPS, no_rule).any()
    assert hits >= 5  # the distance rule is what rejects them
    # a slow push (2 cm/s for 3 s, 6 cm) with the same jitter is motion throughout its middle
    T = 60
    stamps = np.arange(T) * 0.1
    tracks = np.tile([[-0.1, 0.0, 0.02], [0.15, 0.0, 0.01]], (T, 1, 1))
    tracks[:, 0, 0] += 0.06 * np.clip((np.arange(T) - 15) / 30, 0, 1)
    tracks += 0.002 * np.random.default_rng(3).standard_normal(tracks.shape)
    m = moving(tracks, stamps, cfg)
    assert m[20:41, 0].all() and not m[:, 1].any()


def test_missing_detections_are_bridged_for_the_speed_only():
    tracks, hand = push_demo()
    gappy = tracks.copy()
    gappy[20:23, 0] = np.nan
    np.testing.assert_array_equal(anchors(gappy, STAMPS), anchors(tracks, STAMPS))
    p = plan(NAMES, gappy, hand, STAMPS, 40)
    assert np.isnan(p.objects[20:23, 0]).all() and np.isfinite(p.objects[19, 0]).all()
    never = tracks.copy()
    never[:, 1] = np.nan
    assert (speeds(never, STAMPS)[:, 1] == 0).all()


def test_plan_resamples_the_demonstration_to_the_episode_length():
    tracks, hand = push_demo()
    p = plan(NAMES, tracks, hand, STAMPS, 30)
    assert p.objects.shape == (30, 2, 3) and p.hand.shape == (30, 3, 3) and p.anchors.shape == (30, 2)
    np.testing.assert_allclose(p.objects[0], tracks[0])
    np.testing.assert_allclose(p.objects[-1], tracks[-1])
    # step k is at demo time k/29 * 3.9 s; the block's x is linear in between frames
    t = 15 * 3.9 / 29
    np.testing.assert_allclose(p.objects[15, 0, 0], np.interp(t, STAMPS, tracks[:, 0, 0]))
    assert p.anchor_order() == ("block",)
    with pytest.raises(ValueError, match="object names"):
        plan(("block",), tracks, hand, STAMPS, 30)
    with pytest.raises(ValueError, match="strictly increasing"):
        plan(NAMES, tracks, hand, STAMPS[::-1], 30)


def test_edges_around_the_anchor_and_between_two_anchors_once():
    lay = layout()
    on = active_blocks(lay, np.array([True, False]))
    assert on.all()  # anchor <-> ring, <-> three gripper nodes, <-> its points
    assert not active_blocks(lay, np.array([False, True])).any()  # the ring is not a layout anchor
    from common.graph.nodes import GraphLayout

    two = GraphLayout(NAMES, ("block", "ring"))
    both = active_blocks(two, np.array([True, True]))
    obj = [b for b, o in zip(two.blocks, both) if o and b.kind == "object"]
    assert [(b.anchor, b.node) for b in obj] == [("block", "ring")]
    assert sum(o for b, o in zip(two.blocks, both) if b.kind == "hand") == 6
