"""common.pinhole: the model alone (known K and pose), then against the simulator's renders,
every camera of both rigs, TinyRenderer and EGL: ground truth projected, the rendered depth
read there and deprojected lands back on it within 1 mm."""

from __future__ import annotations

import warnings
from collections.abc import Iterator

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from common import pinhole

# fx != fy, a skew, a principal point off centre: every entry of K matters
K = np.array([[310.0, 1.5, 161.0], [0.0, 290.0, 118.5], [0.0, 0.0, 1.0]])


def _pose() -> np.ndarray:
    """A camera 0.6 m up and 0.5 m back, looking down at the table's origin (camera to table)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [-2.3, 0.2, 1.4]).as_matrix()
    T[:3, 3] = [0.45, -0.2, 0.6]
    return T


@pytest.mark.unit
def test_project_known_point_by_hand() -> None:
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.0, -0.5]  # camera 0.5 m behind the table origin, axes as the table's
    uv, z = pinhole.project([0.1 + 0.02, 0.03, 0.5], K, T)  # camera frame (0.02, 0.03, 1.0)
    assert z == pytest.approx(1.0)
    np.testing.assert_allclose(uv, [310.0 * 0.02 + 1.5 * 0.03 + 161.0, 290.0 * 0.03 + 118.5], atol=1e-12)
    uv_cam, z_cam = pinhole.project([0.02, 0.03, 1.0], K)  # no pose: camera frame
    np.testing.assert_allclose(uv_cam, uv, atol=1e-12)
    assert z_cam == pytest.approx(1.0)


@pytest.mark.unit
def test_points_round_trip_exactly() -> None:
    rng = np.random.default_rng(0)
    T = _pose()
    P = rng.uniform([-0.2, -0.2, 0.0], [0.2, 0.2, 0.15], (4, 50, 3))  # any leading shape
    uv, z = pinhole.project(P, K, T)
    assert uv.shape == (4, 50, 2) and z.shape == (4, 50) and np.all(z > 0.3)
    np.testing.assert_allclose(pinhole.deproject(uv, z, K, T), P, atol=1e-12)
    pc = (P - T[:3, 3]) @ T[:3, :3]  # the same points in the camera frame
    np.testing.assert_allclose(pinhole.deproject(uv, z, K), pc, atol=1e-12)
    np.testing.assert_allclose(pinhole.project(pc, K)[0], uv, atol=1e-9)


@pytest.mark.unit
def test_pixels_are_u_column_v_row() -> None:
    grid = pinhole.pixel_grid(3, 4)
    assert grid.shape == (3, 4, 2)
    assert tuple(grid[2, 3]) == (3.0, 2.0)  # grid[v, u] == (u, v)
    depth = np.zeros((3, 4))
    depth[2, 1] = 0.7  # row 2, column 1
    P, ok = pinhole.lift([[1, 2], [2, 1]], depth, K)
    assert ok.tolist() == [True, False]
    np.testing.assert_allclose(pinhole.project(P[0], K)[0], [1, 2], atol=1e-9)
    # a whole image deprojects pixel by pixel
    img = pinhole.deproject(grid, np.full((3, 4), 0.5), K)
    assert img.shape == (3, 4, 3)
    np.testing.assert_allclose(img[2, 1], pinhole.deproject([1.0, 2.0], 0.5, K), atol=1e-15)


@pytest.mark.unit
def test_lift_reads_the_nearest_pixel_and_marks_invalid_depth() -> None:
    T = _pose()
    depth = np.full((240, 320), 0.8)
    depth[10, 20], depth[11, 20] = 0.0, np.nan
    pix = np.array([[20.3, 30.4], [20.0, 10.0], [20.0, 11.0], [-1.0, 5.0], [320.0, 5.0], [5.0, 239.6], [np.nan, 3.0]])
    P, ok = pinhole.lift(pix, depth, K, T)
    assert ok.tolist() == [True, False, False, False, False, False, False]
    assert np.all(np.isnan(P[~ok]))
    # the depth of pixel (20, 30), on the ray through (20.3, 30.4) itself
    np.testing.assert_allclose(P[0], pinhole.deproject(pix[0], 0.8, K, T), atol=1e-15)
    uv, z = pinhole.project(P[0], K, T)
    np.testing.assert_allclose(uv, pix[0], atol=1e-9)
    assert z == pytest.approx(0.8)


@pytest.mark.unit
def test_point_behind_the_camera_has_negative_depth() -> None:
    T = _pose()
    behind = T[:3, 3] - 0.3 * T[:3, 2]
    assert pinhole.project(behind, K, T)[1] == pytest.approx(-0.3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the camera centre itself: no pixel, and no warning about it
        uv, z = pinhole.project(T[:3, 3], K, T)
    assert z == pytest.approx(0.0, abs=1e-12) and not np.all(np.isfinite(uv))


@pytest.mark.unit
@pytest.mark.parametrize("call, name", [
    (lambda: pinhole.project(np.zeros((5, 2)), K), "points"),
    (lambda: pinhole.project(np.zeros(3), np.eye(4)), "K"),
    (lambda: pinhole.project(np.zeros(3), K, np.eye(3)), "T_table_camera"),
    (lambda: pinhole.project(np.zeros(3), np.ones((3, 3))), "K"),
    (lambda: pinhole.deproject(np.zeros((5, 3)), np.ones(5), K), "pixels"),
    (lambda: pinhole.deproject(np.zeros((5, 2)), np.ones(4), K), "depth"),
    (lambda: pinhole.deproject(np.zeros((5, 2)), np.ones(5), K, np.eye(4)[:3]), "T_table_camera"),
    (lambda: pinhole.lift(np.zeros((5, 2)), np.ones(7), K), "depth_image"),
    (lambda: pinhole.lift(np.zeros(5), np.ones((4, 4)), K), "pixels"),
])
def test_bad_shape_raises_naming_it(call, name: str) -> None:
    with pytest.raises(ValueError, match=rf"^{name} must be"):
        call()


# --------------------------------------------------------------------------- against the simulator's renders

TABLE = 0  # the table is the first body of every scene (services/sim/scene.py), its top at z = 0
SCENE = {"block": "square", "textures": False}  # the block is a box, which EGL draws too (services/sim/README.md)


@pytest.fixture(scope="module", params=["tiny", "egl"])
def sim(request) -> Iterator:
    from services.sim.api import SimConfig, SimNode

    n = SimNode(SimConfig(renderer=request.param))
    yield request.param, n
    n.close()


def _box(node):
    """The block's centre, rotation (body to table) and half extents, from the simulator's ground truth."""
    from services.sim.api import object_geometry

    pose = node.ground_truth()["objects"]["orange_square"]
    g = object_geometry("orange_square")
    return pose[:3], Rotation.from_quat(pose[3:]).as_matrix(), np.array([g.half_width, g.half_width, g.height / 2])


def _frames(node, rig: str):
    node.reset("stack", 0, SCENE, rig=rig)
    assert node.cameras() == (["front", "side", "wrist"] if rig == "robot" else ["front", "side"])
    return [node.render(c, segmentation=True) for c in node.cameras()]


def _ray_hits_plane(f, uv, point, normal) -> np.ndarray:
    """Where the ray through pixel ``uv`` meets the plane through ``point`` (table frame), by
    K^-1 and the pose directly (not through the module under test)."""
    o, R = f.T_table_camera[:3, 3], f.T_table_camera[:3, :3]
    d = R @ np.linalg.solve(f.K, [uv[0], uv[1], 1.0])
    return o + (normal @ (point - o)) / (normal @ d) * d


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("rig", ["robot", "demo"])
def test_block_top_centre_round_trips_through_the_render(sim, rig: str) -> None:
    """The block's top-face centre projects into every camera; on the ray through the pixel it
    falls in, the top face's point (ground truth) projects onto that pixel's centre, and the
    rendered depth there deprojects back onto it within 1 mm."""
    renderer, node = sim
    for f in _frames(node, rig):
        c, R, he = _box(node)
        top = c + R @ [0.0, 0.0, he[2]]
        uv, z = pinhole.project(top, f.K, f.T_table_camera)
        px = np.rint(uv)
        h, w = f.depth.shape
        assert z > 0 and 0 <= px[0] < w and 0 <= px[1] < h, (renderer, rig, f.camera, uv)
        assert f.segmentation[int(px[1]), int(px[0])] == node.scene.names["orange_square"], (renderer, rig, f.camera)
        gt = _ray_hits_plane(f, px, top, R[:, 2])
        assert np.all(np.abs((R.T @ (gt - c))[:2]) < he[:2] - 0.005)  # well inside the top face
        np.testing.assert_allclose(pinhole.project(gt, f.K, f.T_table_camera)[0], px, atol=1e-6)
        P, ok = pinhole.lift(px, f.depth, f.K, f.T_table_camera)
        err = float(np.linalg.norm(P - gt))
        assert ok and err <= 0.001, f"{renderer} {rig} {f.camera}: {1000 * err:.3f} mm"


def _box_distance(P: np.ndarray, c: np.ndarray, R: np.ndarray, he: np.ndarray) -> np.ndarray:
    """Signed distance of table-frame points to the surface of the box (centre c, rotation R)."""
    q = np.abs((P - c) @ R) - he
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("rig", ["robot", "demo"])
def test_mask_pixels_lift_onto_the_objects_surfaces(sim, rig: str) -> None:
    """Every pixel of the block's and the table's segmentation deprojects onto that object's
    surface (the box's faces, the table top z = 0) within 1 mm and projects back onto itself."""
    renderer, node = sim
    for f in _frames(node, rig):
        c, R, he = _box(node)
        for body, distance in ((node.scene.names["orange_square"], lambda P: _box_distance(P, c, R, he)),  # noqa: B023 - used here
                               (TABLE, lambda P: P[:, 2])):
            v, u = np.nonzero(f.segmentation == body)
            assert len(u) > (50 if body != TABLE else 20000), (renderer, rig, f.camera, body)
            pix = np.stack([u, v], axis=-1)
            P, ok = pinhole.lift(pix, f.depth, f.K, f.T_table_camera)
            assert ok.all(), (renderer, rig, f.camera, body)
            off = np.abs(distance(P))
            assert off.max() <= 0.001, f"{renderer} {rig} {f.camera} body {body}: {1000 * off.max():.3f} mm"
            back, z = pinhole.project(P, f.K, f.T_table_camera)
            np.testing.assert_allclose(back, pix, atol=1e-6)
            np.testing.assert_allclose(z, f.depth[v, u], rtol=1e-9)
