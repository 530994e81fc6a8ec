"""The demonstration graph file: written and read back whole, refused by name when it is not one."""

import json

import numpy as np
import pytest

from common.graph import demo_graph as dg
from common.graph.attention import plan
from common.graph.config import GraphConfig


def graph(T=20, perception="groundtruth") -> dg.DemoGraph:
    stamps = np.arange(T) * 0.4
    objects = np.tile([[0.0, 0.0, 0.02], [0.2, 0.0, 0.01]], (T, 1, 1))
    objects[:, 0, 0] += np.clip((np.arange(T) - 5) / 10, 0, 1) * 0.2  # object "a" moves from frame 5 to 15
    objects[:2, 1] = np.nan  # "b" unseen at first
    hand = np.stack([objects[:, 0] + [-0.03, -0.01, 0], objects[:, 0] + [-0.03, 0.01, 0], objects[:, 0] + [-0.03, 0, 0.09]], axis=1)
    ap = np.where((np.arange(T) >= 4) & (np.arange(T) < 16), 0.05, 0.09)
    return dg.build(("a", "b"), stamps, objects, np.zeros((T, 2), bool), hand, ap, ap < 0.07, [(4, "grasp"), (16, "release")],
                    {"perception": perception, "task": "stack", "source": "x.mcap"}, GraphConfig())


def test_save_and_load_give_back_every_array_and_the_metadata(tmp_path):
    g = graph()
    g2 = dg.load(g.save(tmp_path / "g.npz"))
    for k in dg.ARRAYS:
        np.testing.assert_array_equal(getattr(g2, k), getattr(g, k), err_msg=k)
    assert g2.names == ("a", "b") and g2.events == ((4, "grasp"), (16, "release"))
    assert g2.meta["perception"] == "groundtruth" and g2.meta["version"] == dg.VERSION and g2.meta["format"] == dg.FORMAT
    assert g2.config == GraphConfig()
    with np.load(tmp_path / "g.npz", allow_pickle=False) as z:  # plain arrays and a JSON string: no pickle needed
        assert json.loads(str(z["meta"]))["names"] == ["a", "b"]


def test_views_travel_with_the_file(tmp_path):
    g = graph(perception="learned")
    g = dg.DemoGraph(**{**g.__dict__, "views": {"depth": np.ones((20, 4, 5), np.float32)}})
    assert dg.load(g.save(tmp_path / "g.npz")).views["depth"].shape == (20, 4, 5)


def test_anchors_follow_the_moving_object_and_plan_is_attention_on_the_smoothed_tracks():
    g = graph()
    assert not g.anchors[:, 1].any()  # b never moves
    assert g.anchors[:, 0].all()  # a moves, and is the closest-in-the-future mover before
    assert g.moving[8:12, 0].all() and not g.moving[:3, 0].any()
    p = g.plan(10)
    ref = plan(g.names, g.tracks, g.hand, g.stamps, 10, g.config)
    np.testing.assert_array_equal(p.anchors, ref.anchors)
    np.testing.assert_allclose(p.objects, ref.objects)
    lay = g.layout(p, start=13)
    assert lay.anchors == ("a",) and lay.start == 13 and lay.wrist_edge


def test_smoothing_bridges_gaps_inside_a_track_but_never_invents_one_before_its_first_sighting():
    stamps = np.arange(30) * 0.04  # 25 fps: a window of 23 frames
    rng = np.random.default_rng(0)
    x = np.zeros((30, 1, 3)) + 0.002 * rng.standard_normal((30, 1, 3))
    x[:3] = np.nan
    x[10:12] = np.nan
    s = dg.smooth(x, stamps, GraphConfig())
    assert np.isnan(s[:3]).all() and np.isfinite(s[3:]).all()
    assert np.std(s[3:, 0, 0]) < 0.5 * np.nanstd(x[3:, 0, 0])  # jitter smoothed


def test_gripper_schedule_is_the_hands_services_for_the_controller():
    g = graph(T=31)
    text, override = g.gripper_schedule("stack")
    # closed in frames 4..15 of 31; the plan puts episode step k at frame k * 30 / 29, and the
    # action of step k takes the state at step k + 1's time (frame 4.1 closed .. 15.5 -> 16 open)
    assert text == "open*3,closed*11,open*16"
    assert override.shape[0] == 30


def test_a_file_of_another_format_or_a_newer_version_is_refused_by_name(tmp_path):
    p = graph().save(tmp_path / "g.npz")
    with np.load(p, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(str(data["meta"]))
    for change, words in (({"version": dg.VERSION + 1}, "version"), ({"format": "other"}, "format")):
        np.savez(tmp_path / "bad.npz", **{**data, "meta": np.array(json.dumps({**meta, **change}))})
        with pytest.raises(ValueError, match=words):
            dg.load(tmp_path / "bad.npz")
    np.savez(tmp_path / "bad.npz", **{k: v for k, v in data.items() if k != "anchors"})
    with pytest.raises(ValueError, match="anchors"):
        dg.load(tmp_path / "bad.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a demonstration graph"):
        dg.load(tmp_path / "junk.npz")
    with pytest.raises(ValueError, match="no such"):
        dg.load(tmp_path / "absent.npz")
    with pytest.raises(ValueError, match=".npz"):
        graph().save(tmp_path / "g.json")


def test_unknown_perception_and_wrong_shapes_are_refused():
    g = graph()
    with pytest.raises(ValueError, match="perception"):
        dg.DemoGraph(**{**g.__dict__, "meta": {"perception": "magic"}})
    with pytest.raises(ValueError, match="gripper"):
        dg.DemoGraph(**{**g.__dict__, "gripper": g.gripper[:-1]})
