"""services/sim/api.py, the simulator as a library: what it names is all there is, and its helpers
agree with the simulator they stand for."""

from __future__ import annotations

import ast
import inspect

import numpy as np
import pytest

from services.sim import api
from tests.conftest import ROOT


@pytest.mark.unit
def test_the_api_names_what_it_exports_and_each_name_says_what_it_is():
    source = (ROOT / "services/sim/api.py").read_text()
    public = set()
    for node in ast.parse(source).body:  # the module's own public names: imported or defined at top level
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            public |= {(a.asname or a.name).split(".")[0] for a in node.names}
        elif isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            public.add(node.name)
    public = {n for n in public if not n.startswith("_") and n not in ("annotations", "np", "p")}
    assert public == set(api.__all__), f"exported but not in __all__: {public - set(api.__all__)}; in __all__, absent: {set(api.__all__) - public}"
    assert api.__all__ == sorted(api.__all__)
    lines = {ln.strip().split('"')[1]: ln for ln in source.splitlines() if ln.strip().startswith('"') and ln.strip().split('"')[1] in api.__all__}
    assert set(lines) == set(api.__all__) and all("  # " in ln for ln in lines.values()), "each name of __all__ on its own line with a comment"
    for name in api.__all__:
        obj = getattr(api, name)
        if inspect.isfunction(obj):
            assert (obj.__doc__ or "").strip(), f"{name} has no docstring"


@pytest.fixture(scope="module")
def robot():
    with api.SimNode() as node:
        node.reset("push-straight", 0, rig="robot")
        yield node


def _matrix(pos, quat) -> np.ndarray:
    import pybullet as p

    T = np.eye(4)
    T[:3, :3] = np.asarray(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
    T[:3, 3] = pos
    return T


@pytest.mark.unit
@pytest.mark.slow
def test_the_wrist_camera_in_the_hand_is_where_the_node_renders_it(robot):
    T_table_hand = _matrix(*robot.scene.robot.hand_pose())
    got = T_table_hand @ api.wrist_camera_in_hand()
    np.testing.assert_allclose(got, robot.render("wrist").T_table_camera, atol=1e-9)


@pytest.mark.unit
@pytest.mark.slow
def test_layout_and_geometry_name_the_tasks_objects(robot):
    xy = api.layout_positions("push-straight")
    assert set(xy) == {"block", "ring"} and all(v.shape == (2,) for v in xy.values())
    for name in robot.scene.names:  # every object of the scene has its size
        g = api.object_geometry(name)
        assert 0 < g.half_width <= g.radius and g.height > 0
    assert api.object_geometry("tall_can").height > api.object_geometry("can").height
    with pytest.raises(ValueError, match="'teapot': expected one of yellow_octagon"):
        api.object_geometry("teapot")


@pytest.mark.unit
@pytest.mark.slow
def test_the_hand_helpers_agree_with_the_demo_episode():
    with api.SimNode() as node:
        hs = node.reset("stack", 0, rig="demo")
        script = api.hand_trajectory(node)
        assert script.shape == (node.episode_length + 1, 6)
        np.testing.assert_array_equal(script, node._script)  # what demo_step follows
        lo, hi = api.hand_aperture_range()
        assert 0 < lo < hi and lo <= hs.aperture <= hi + 1e-3
        hand = node.scene.hand
        hand.teleport([0.05, -0.02, 0.1], 0.3, 0.0, 0.05)  # no physics step: the tips are where asked at once
        tips = hand.keypoints()
        assert abs(hand.aperture() - 0.05) < 2e-3
        np.testing.assert_allclose((tips["thumb_tip"] + tips["index_tip"]) / 2, [0.05, -0.02, 0.1], atol=0.01)
        frame, link = api.render_with_links(node, node.camera_spec("front"))
        plain = node.render("front", segmentation=True)
        np.testing.assert_array_equal(frame.segmentation, plain.segmentation)
        np.testing.assert_array_equal(frame.rgb, plain.rgb)
        on_hand = frame.segmentation == hand.body
        seen = set(np.unique(link[on_hand]).tolist())
        assert {api.hand_keypoint_link(n) for n in ("wrist", "thumb_tip", "index_tip")} <= seen, seen
        assert np.all(link[frame.segmentation < 0] == -2)
        with pytest.raises(ValueError, match="hand keypoint 'elbow'"):
            api.hand_keypoint_link("elbow")
