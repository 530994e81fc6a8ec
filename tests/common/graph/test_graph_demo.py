"""The demonstration frame by frame (DemoGraph) in the one demonstration file: written and read back whole, with the
plan resampled to the episode; a file of another format, a newer version or missing arrays is refused by name."""

import json

import numpy as np
import pytest

from common.graph import demo_graph as dg
from common.graph import demo as demo_file
from common.graph.attention import anchors, plan
from common.graph.demo import ImitationDemo
from common.graph.config import GraphConfig

pytestmark = pytest.mark.unit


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
    path = ImitationDemo.from_frames(g).save(tmp_path / "g.npz")
    d = ImitationDemo.load(path)
    g2 = d.frames
    for k in dg.ARRAYS:
        np.testing.assert_array_equal(getattr(g2, k), getattr(g, k), err_msg=k)
    assert g2.names == ("a", "b") and g2.events == ((4, "grasp"), (16, "release"))
    assert g2.meta["perception"] == "groundtruth" and g2.config == GraphConfig()
    assert d.task == "stack" and d.T == 30 and d.perception == "groundtruth"  # the plan, resampled to stack's episode
    with np.load(path, allow_pickle=False) as z:  # plain arrays and a JSON string: no pickle needed
        meta = json.loads(str(z["meta"]))
        assert meta["format"] == demo_file.FORMAT and meta["version"] == demo_file.VERSION and meta["frames"]["names"] == ["a", "b"]


def test_views_travel_with_the_file(tmp_path):
    g = graph(perception="learned")
    g = dg.DemoGraph(**{**g.__dict__, "views": {"depth": np.ones((20, 4, 5), np.float32)}})
    back = ImitationDemo.load(ImitationDemo.from_frames(g).save(tmp_path / "g.npz"))
    assert back.frames.views["depth"].shape == (20, 4, 5)


def test_frames_survive_registration(tmp_path):
    d = ImitationDemo.from_frames(graph())
    turned, _ = d.registered({"a": np.zeros(3), "b": np.array([0.0, 0.2, 0.0])}, "learned")
    back = ImitationDemo.load(turned.save(tmp_path / "r.npz"))
    assert back.registration["by"] == "learned" and back.frames is not None
    np.testing.assert_array_equal(back.frames.gripper, d.frames.gripper)  # the stacking tasks' gripper sequence is kept


def test_anchors_follow_the_moving_object_and_attention_smooths_once():
    g = graph()
    assert not g.anchors[:, 1].any()  # b never moves
    assert g.anchors[:, 0].all()  # a moves, and is the closest-in-the-future mover before
    assert g.moving[8:12, 0].all() and not g.moving[:3, 0].any()
    # attention ran on the tracks as perception gave them (it smooths them itself), not on the smoothed ones
    np.testing.assert_array_equal(g.anchors, anchors(g.objects, g.stamps, g.config, g.names))
    p = g.plan(10)
    ref = plan(g.names, g.tracks, g.hand, g.stamps, 10, g.config, g.anchors)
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


def _legacy_file(g: dg.DemoGraph, path) -> None:
    """What veg demo parse wrote before the one file: veg.demo_graph version 1, frames only."""
    meta, arrays = g.to_arrays()
    np.savez_compressed(path, meta=np.array(json.dumps({**meta, "format": "veg.demo_graph", "version": 1})), **arrays)


def test_version_1_files_are_read_and_anything_else_refused_by_name(tmp_path):
    g = graph()
    _legacy_file(g, tmp_path / "v1.npz")
    old = ImitationDemo.load(tmp_path / "v1.npz")
    np.testing.assert_array_equal(old.frames.gripper, g.gripper)
    np.testing.assert_allclose(old.plan.objects, ImitationDemo.from_frames(g).plan.objects)
    p = ImitationDemo.from_frames(g).save(tmp_path / "g.npz")
    with np.load(p, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(str(data["meta"]))
    for change, words in (({"version": demo_file.VERSION + 1}, "version 3; this code reads up to version 2"),
                          ({"format": "other"}, "format 'other'"), ({"format": "veg.demo_graph", "version": 2}, "only version 1")):
        np.savez(tmp_path / "bad.npz", **{**data, "meta": np.array(json.dumps({**meta, **change}))})
        with pytest.raises(ValueError, match=words):
            ImitationDemo.load(tmp_path / "bad.npz")
    np.savez(tmp_path / "bad.npz", **{k: v for k, v in data.items() if k != "frames_anchors"})
    with pytest.raises(ValueError, match="anchors"):
        ImitationDemo.load(tmp_path / "bad.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a veg.demonstration file"):
        ImitationDemo.load(tmp_path / "junk.npz")
    with pytest.raises(OSError, match="no such"):
        ImitationDemo.load(tmp_path / "absent.npz")
    with pytest.raises(ValueError, match=".npz"):
        ImitationDemo.from_frames(g).save(tmp_path / "g.json")


def test_unknown_perception_and_wrong_shapes_are_refused():
    g = graph()
    with pytest.raises(ValueError, match="perception"):
        dg.DemoGraph(**{**g.__dict__, "meta": {"perception": "magic"}})
    with pytest.raises(ValueError, match="gripper"):
        dg.DemoGraph(**{**g.__dict__, "gripper": g.gripper[:-1]})


def test_a_registered_demonstration_is_retimed_to_a_far_robot_and_its_gripper_schedule_with_it(tmp_path):
    """The robot starts 22 cm from where the hand grasps (frame 4 of 20): on the demonstration's clock
    its gripper would close on air; retimed, the plan holds its start while the arm closes the gap,
    the schedule closes later, and both travel in the file."""
    d = ImitationDemo.from_frames(graph())
    start = {"a": np.array([0.0, 0.0, 0.02]), "b": np.array([0.2, 0.0, 0.01])}
    reg, _ = d.registered(start, "learned")
    with pytest.raises(ValueError, match="not registered"):
        d.retimed(np.zeros(3), 0.024)
    near = reg.retimed(np.array([-0.03, 0.0, 0.02]), 0.024)  # at the hand's place already
    assert near.timing["reach_steps"] == 0
    far = reg.retimed(np.array([-0.25, 0.0, 0.02]), 0.024)
    assert far.timing["changed"] and far.timing["reach_steps"] > 5 and far.timing["by"] == "a"
    assert np.allclose(far.plan.objects[: int(far.timing["reach_steps"]), 0], reg.plan.objects[0, 0])  # the start, held
    g = far.frames
    uniform, _ = g.gripper_schedule("stack")
    from common.gripper import demo_gripper_schedule

    text, _ = demo_gripper_schedule(g.gripper_states(), "stack", g.stamps, far.timing["times"])
    n_open = lambda t: int(t.split(",")[0].split("*")[1])  # noqa: E731
    assert n_open(text) > n_open(uniform), (text, uniform)
    back = ImitationDemo.load(far.save(tmp_path / "far.npz"))
    assert back.timing == far.timing
    np.testing.assert_allclose(back.plan.objects, far.plan.objects)
    with pytest.raises(ValueError, match="retimed already"):
        far.retimed(np.zeros(3), 0.024)
