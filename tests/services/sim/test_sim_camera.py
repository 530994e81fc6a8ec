"""Cameras: determinism, intrinsics/extrinsics consistency, the hand's appearance."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from common import pinhole
from services.sim import camera as cam
from services.sim import objects as obj
from services.sim.config import SimConfig
from services.sim.node import SimNode, run_demonstration


def _skin_mask(rgb: np.ndarray) -> np.ndarray:
    """Skin-toned pixels: red > green > blue with the hand's ratios (not yellow/orange/grey)."""
    r, g, b = (rgb[..., k].astype(int) for k in range(3))
    return (r > 120) & (r - g >= 20) & (r - g <= 80) & (g > b) & (b >= 0.45 * r) & (b <= 0.85 * r)


@pytest.mark.unit
@pytest.mark.slow
def test_same_seed_same_frames(node: SimNode) -> None:
    other = SimNode(SimConfig())
    try:
        frames = []
        for n in (node, other):
            n.reset("push-straight", 11, {"clutter": 3})
            n.step(np.array([0.02, 0.01, -0.02, 0.1]))
            frames.append([n.render(c) for c in n.cameras()])
        for fa, fb in zip(*frames):
            assert np.array_equal(fa.rgb, fb.rgb) and np.array_equal(fa.depth, fb.depth)
        # The same node reset again reproduces itself too.
        node.reset("push-straight", 11, {"clutter": 3})
        node.step(np.array([0.02, 0.01, -0.02, 0.1]))
        again = node.render("front")
        assert np.array_equal(again.rgb, frames[0][0].rgb) and np.array_equal(again.depth, frames[0][0].depth)
        # A different seed differs.
        node.reset("push-straight", 12, {"clutter": 3})
        assert not np.array_equal(node.render("front").rgb, frames[0][0].rgb)
    finally:
        other.close()


@pytest.mark.unit
@pytest.mark.slow
def test_frame_shapes_and_types(node: SimNode) -> None:
    node.reset("stack", 0)
    assert node.cameras() == ["front", "side", "wrist"]
    for c in node.cameras():
        f = node.render(c)
        assert f.camera == c
        assert f.rgb.shape == (240, 320, 3) and f.rgb.dtype == np.uint8
        assert f.depth.shape == (240, 320) and f.depth.dtype == np.float32
        assert f.K.shape == (3, 3) and f.T_table_camera.shape == (4, 4)
        R = f.T_table_camera[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
        assert np.all((f.depth == 0.0) | ((f.depth > 0.0) & (f.depth < 3.0)))  # 0: nothing there (invalid)
        assert (f.depth > 0).mean() > 0.5
    with pytest.raises(ValueError, match="front, side, wrist"):
        node.render("ceiling")


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("camera", ["front", "side", "wrist"])
def test_projection_hits_object_at_expected_depth(node: SimNode, camera: str) -> None:
    node.reset("push-straight", 4)
    f = node.render(camera, segmentation=True)
    gt = node.ground_truth()["objects"]["yellow_octagon"][:3]
    (u, v), z = pinhole.project(gt, f.K, f.T_table_camera)
    ui, vi = int(round(u)), int(round(v))
    assert 0 <= ui < 320 and 0 <= vi < 240, (u, v)
    # The pixel shows the octagon, at the depth of its near surface (within its size).
    assert f.segmentation[vi, ui] == node.scene.names["yellow_octagon"]
    assert z - obj.OCTAGON.radius - 0.005 <= f.depth[vi, ui] <= z + 0.002


@pytest.mark.unit
@pytest.mark.slow
def test_depth_of_table_matches_ray_plane_intersection(node: SimNode) -> None:
    node.reset("push-straight", 0)
    f = node.render("front", segmentation=True)
    table = 0  # the first body created is the table
    K_inv = np.linalg.inv(f.K)
    checked = 0
    for v in range(10, 240, 23):
        for u in range(10, 320, 29):
            if f.segmentation[v, u] != table:
                continue
            ray = f.T_table_camera[:3, :3] @ (K_inv @ np.array([u, v, 1.0]))  # z_cam = 1 per unit
            o = f.T_table_camera[:3, 3]
            s = -o[2] / ray[2]  # intersection with z = 0, in units of camera depth
            assert f.depth[v, u] == pytest.approx(s, rel=0.01, abs=0.003), (u, v)
            checked += 1
    assert checked > 30


@pytest.mark.unit
@pytest.mark.slow
def test_hand_is_skin_coloured_robot_is_not(node: SimNode) -> None:
    for _ in run_demonstration(node, "push-straight", 0):
        if node.t == 10:
            break
    demo = node.render("front", segmentation=True)
    hand_px = demo.segmentation == node.scene.hand.body
    assert hand_px.sum() > 300
    skin = _skin_mask(demo.rgb)
    assert (skin & hand_px).sum() > 0.25 * hand_px.sum()  # the rest is the blue sleeve and shading
    assert (skin & ~hand_px).sum() < 20  # nothing else in the scene is skin-toned
    node.reset("push-straight", 0)
    robot = node.render("front", segmentation=True)
    assert (robot.segmentation == node.scene.robot.body).sum() > 300
    assert _skin_mask(robot.rgb).sum() < 20


@pytest.mark.unit
@pytest.mark.slow
def test_demo_camera_differs_from_robot_camera(node: SimNode) -> None:
    node.reset("stack", 0, rig="demo")
    demo_T = node.render("front").T_table_camera
    assert node.cameras() == ["front", "side"]
    node.reset("stack", 0)
    robot_T = node.render("front").T_table_camera
    assert np.linalg.norm(demo_T[:3, 3] - robot_T[:3, 3]) > 0.05


@pytest.mark.unit
@pytest.mark.slow
def test_wrist_camera_follows_hand(node: SimNode) -> None:
    node.reset("push-straight", 0)
    a = node.render("wrist").T_table_camera
    node.step(np.array([0.03, 0.0, 0.0, 0.0]))
    b = node.render("wrist").T_table_camera
    assert b[0, 3] - a[0, 3] == pytest.approx(0.03, abs=0.006)


@pytest.mark.unit
def test_intrinsics_and_linearisation() -> None:
    K = cam.intrinsics(640, 480, 60.0, "egl")
    assert K[0, 0] == K[1, 1] == pytest.approx(240 / np.tan(np.radians(30)))
    assert (K[0, 2], K[1, 2]) == (319.5, 239.5)
    assert tuple(cam.intrinsics(640, 480, 60.0, "tiny")[:2, 2]) == (320.0, 239.0)
    with pytest.raises(ValueError, match="renderer"):
        cam.intrinsics(640, 480, 60.0, "povray")
    near, far = 0.1, 2.0
    for d in (0.1, 0.5, 1.7, 1.99):
        zbuf = (far + near) / (far - near) / 2 - far * near / ((far - near) * d) + 0.5  # OpenGL, mapped to [0,1]
        assert cam.linearize_depth(np.array([zbuf]), near, far)[0] == pytest.approx(d, rel=1e-5)
    assert cam.linearize_depth(np.array([1.0]), near, far)[0] == 0.0  # the far plane: nothing there (EGL)
    assert cam.linearize_depth(np.array([np.nextafter(np.float32(1), np.float32(0))]), near, far)[0] == 0.0  # TinyRenderer


@pytest.mark.unit
@pytest.mark.slow
def test_high_resolution_available() -> None:
    n = SimNode(SimConfig(width=640, height=480, substeps=24))
    try:
        n.reset("pour", 0)
        f = n.render("front")
        assert f.rgb.shape == (480, 640, 3) and tuple(f.K[:2, 2]) == (320.0, 239.0)  # TinyRenderer's centre
    finally:
        n.close()


def _mesh_bodies(n: SimNode) -> set[int]:
    """The scene's objects whose visual is a mesh built from vertex data (services/sim/textures.py:
    the octagon, the cans, the ring, the mug); the robot's meshes come from files."""
    return {b for b in n.scene.names.values() for v in n.bc.getVisualShapeData(b) if v[2] == p.GEOM_MESH}


@pytest.mark.unit
@pytest.mark.slow
def test_egl_renderer_agrees_with_tiny_renderer_on_depth(node: SimNode) -> None:
    """EGL's depth agrees with TinyRenderer's wherever it draws the scene. It does not draw a mesh
    built from vertex data (this pybullet build's EGL plugin; services/sim/README.md): on those
    bodies' pixels EGL's segmentation shows what lies behind them, checked too, so a build that fixes it is noticed."""
    egl = SimNode(SimConfig(renderer="egl"))
    try:
        egl.reset("stack", 0)
        node.reset("stack", 0)
        a, b = egl.render("front", segmentation=True), node.render("front", segmentation=True)
        assert a.rgb.shape == b.rgb.shape and a.rgb.std() > 10  # a real image, not an empty scene
        meshes = _mesh_bodies(node)
        assert meshes, "the stack scene has mesh bodies (the ring, the octagon)"
        on_mesh = np.isin(b.segmentation, list(meshes))
        close = np.abs(a.depth - b.depth) < 0.01
        assert close[~on_mesh].mean() > 0.97
        # the known defect: EGL draws no vertex-data mesh (where TinyRenderer sees one, EGL sees what lies behind it)
        assert on_mesh.sum() > 100 and np.isin(a.segmentation[on_mesh], list(meshes)).mean() < 0.05
    finally:
        egl.close()


def _table_heights(n: SimNode, up, K: np.ndarray | None = None) -> np.ndarray:
    """Deproject the rendered table pixels of a front-like camera (``up``: its roll) to table z."""
    base = n.camera_spec("front")
    eye = base.T_table_camera[:3, 3]
    spec = cam.CameraSpec("t", base.fov_deg, base.near, base.far, cam.look_at(eye, eye + base.T_table_camera[:3, 2], up))
    f = cam.render(n.bc, spec, n.config.width, n.config.height, n.variation.lighting, n._renderer, True)
    K = f.K if K is None else K
    v, u = np.nonzero(f.segmentation == 0)  # the table is the scene's first body
    return pinhole.deproject(np.stack([u, v], axis=-1), f.depth[v, u], K, f.T_table_camera)[:, 2]


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("renderer", ["tiny", "egl"])
def test_published_K_deprojects_the_table_onto_z0(renderer: str) -> None:
    """The K a frame carries is the renderer's own: its depth deprojects onto the table top
    (z = 0) within 0.3 mm, upright and rolled 90 degrees (which pins cx as well as cy)."""
    n = SimNode(SimConfig(renderer=renderer))
    try:
        n.reset("push-straight", 0)
        for up in [(0.0, 0.0, 1.0), (0.0, 1.0, 0.0)]:
            z = _table_heights(n, up)
            assert z.size > 20000 and np.abs(z).max() < 0.0003, f"{renderer} up={up}: {1000 * np.abs(z).max():.2f} mm"
        if renderer == "tiny":  # the K published before, (W-1)/2 and (H-1)/2, is half a pixel off here
            old = cam.intrinsics(320, 240, n.camera_spec("front").fov_deg, "egl")
            assert np.abs(_table_heights(n, (0.0, 0.0, 1.0), old)).max() > 0.0015
    finally:
        n.close()


@pytest.mark.unit
@pytest.mark.slow
def test_nothing_in_view_is_zero_depth_not_the_far_plane(node: SimNode) -> None:
    from services.sim.service import frame_message

    node.reset("push-straight", 0)
    sky = cam.CameraSpec("sky", 60.0, 0.05, 3.0, cam.look_at([0.0, 0.0, 0.5], [0.0, 0.3, 3.0]))
    f = cam.render(node.bc, sky, 320, 240, node.variation.lighting, node._renderer)
    assert np.all(f.depth == 0.0)
    msg = frame_message(f, 1)
    assert np.all(msg.depth.data == 0)  # uint16 0: invalid, as a RealSense reports it
    front = node.render("front")
    assert np.all((front.depth == 0) | ((front.depth > 0.05) & (front.depth < 3.0)))
