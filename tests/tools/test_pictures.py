"""``veg cost-curves`` and ``veg overlay``: PNGs of the expected size, with what they claim drawn."""

import re

import cv2
import numpy as np
import pytest

from common.graph import demo_graph as dg
from common.graph.demo import ImitationDemo
from common.graph.drawing import COLOURS, draw_graph
from tests.helpers.demo_recording import stack_recording  # noqa: F401 - the session fixture


@pytest.fixture(scope="module")
def stack_graph(stack_recording, tmp_path_factory):
    from services.demo.node import open_recording, parse_groundtruth

    return ImitationDemo.from_frames(parse_groundtruth(open_recording(stack_recording))).save(tmp_path_factory.mktemp("g") / "stack.npz")


@pytest.mark.unit
@pytest.mark.slow
def test_cost_curves_writes_a_png_of_the_asked_size_with_the_curve_drawn(veg, stack_graph, tmp_path):
    # one execution keeps it quick; correct < halfway < wrong is test_graph_groundtruth's
    out = tmp_path / "curves.png"
    r = veg("cost-curves", "--demo-graph", str(stack_graph), "--out", str(out), "--variants", "wrong", "--size", "640x360")
    assert r.returncode == 0, r.stderr
    img = cv2.imread(str(out))
    assert img is not None and img.shape == (360, 640, 3)
    mean = re.findall(r"wrong\s+seed 1 success=False\s+mean cost ([\d.]+)", r.stdout)
    assert mean and 0.3 < float(mean[0]) < 2, r.stdout  # every step valid (NaN would print nan), well above a correct run's ~0.24
    curve = np.all(np.abs(img.astype(int) - (180, 119, 31)) <= 12, axis=2)  # matplotlib's first colour (#1f77b4), BGR
    assert curve.sum() > 500


@pytest.mark.unit
@pytest.mark.slow
def test_overlay_writes_a_contact_sheet_with_nodes_and_edges_on_both_sides(veg, stack_recording, stack_graph, tmp_path):
    out = tmp_path / "overlay.png"
    r = veg("overlay", str(stack_recording), "--demo-graph", str(stack_graph), "--out", str(out), "--steps", "0,15")
    assert r.returncode == 0, r.stderr
    sheet = cv2.imread(str(out))
    assert sheet.shape == (2 * 240, 2 * 320, 3)  # one row per step, demonstration | robot
    for half in (sheet[:, :320], sheet[:, 320:]):
        for colour in ("edge", "anchor", "object", "hand"):
            hit = np.all(np.abs(half.astype(int) - COLOURS[colour]) <= 2, axis=2)
            assert hit.sum() > 5, colour


@pytest.mark.unit
def test_a_node_is_drawn_where_its_pixel_lifts_from_and_not_from_behind_the_camera():
    from common.pinhole import lift

    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [-1, 0, 0], [0, 0, -1]]
    T[:3, 3] = [0.1, 0.0, 0.6]
    P, ok = lift(np.array([[200, 50]]), np.full((240, 320), 0.5), K, T)  # (u, v) = (col 200, row 50)
    assert ok.all()
    behind = T[:3, 3] + T[:3, :3] @ [0, 0, -1.0]
    img = draw_graph(np.zeros((240, 320, 3), np.uint8), K, T, {"a": P[0], "b": behind},
                     {"a": "anchor", "b": "object"}, [("a", "b")], "")
    v, u = np.nonzero(np.all(np.abs(img.astype(int) - COLOURS["anchor"]) <= 2, axis=2))
    assert len(u) > 20 and abs(u.mean() - 200) < 0.5 and abs(v.mean() - 50) < 0.5
    assert not np.all(np.abs(img.astype(int) - COLOURS["object"]) <= 2, axis=2).any()  # behind the camera: not drawn
    assert not np.all(np.abs(img.astype(int) - COLOURS["edge"]) <= 2, axis=2).any()  # nor its edge


@pytest.mark.unit
@pytest.mark.slow
def test_bad_arguments_exit_2_before_any_work(veg, stack_recording, stack_graph, tmp_path):
    g = ImitationDemo.load(stack_graph).frames
    push = ImitationDemo.from_frames(dg.DemoGraph(**{**g.__dict__, "meta": {**g.meta, "task": "push-straight"}})).save(tmp_path / "push.npz")
    png = str(tmp_path / "x.png")
    cases = [
        (["cost-curves", "--demo-graph", str(stack_graph), "--out", str(tmp_path / "x.jpg")], ".png"),
        (["cost-curves", "--demo-graph", str(stack_graph), "--out", png, "--size", "10x10"], "--size"),
        (["cost-curves", "--demo-graph", str(stack_graph), "--out", png, "--variants", "correct,upside-down"], "--variants"),
        (["cost-curves", "--demo-graph", str(tmp_path / "none.npz"), "--out", png], "no such"),
        (["cost-curves", "--demo-graph", str(push), "--out", png], "'push-straight'"),
        (["overlay", str(stack_recording), "--demo-graph", str(stack_graph), "--out", png, "--steps", "0,99"], "--steps [99]"),
        (["overlay", str(stack_recording), "--demo-graph", str(stack_graph), "--out", png, "--camera", "top"], "--camera 'top'"),
        (["overlay", str(tmp_path / "none.mcap"), "--demo-graph", str(stack_graph), "--out", png], "no such recording"),
    ]
    for argv, words in cases:
        r = veg(*argv)
        assert r.returncode == 2 and words in r.stderr, (argv, r.returncode, r.stderr)
    assert not (tmp_path / "x.png").exists()


@pytest.mark.unit
@pytest.mark.slow
def test_a_demonstration_whose_objects_the_robot_scene_lacks_is_named_not_drawn_as_nan(veg, stack_graph, tmp_path):
    g = ImitationDemo.load(stack_graph).frames
    other = ImitationDemo.from_frames(dg.DemoGraph(**{**g.__dict__, "names": ("obj0", "obj1")})).save(tmp_path / "other.npz")  # a detector's own names
    r = veg("cost-curves", "--demo-graph", str(other), "--out", str(tmp_path / "x.png"))
    assert r.returncode == 1 and "no node corresponds" in r.stderr and "obj0" in r.stderr
    assert not (tmp_path / "x.png").exists()
