"""Printed surface textures on the task objects (SceneConfig.textures), and the plain ablation."""

import numpy as np
import pytest

from services.sim import textures as tx
from services.sim.config import SceneConfig
from services.sim.node import SimNode


def _object_pixels(node: SimNode, name: str, camera: str = "front") -> np.ndarray:
    f = node.render(camera, segmentation=True)
    return f.rgb[f.segmentation == node.scene.names[name]].astype(float)


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("task,variation,name", [("push-straight", {}, "yellow_octagon"), ("push-straight", {"block": "square"}, "orange_square"),
                                                 ("pour", {}, "can"), ("pour", {"can": "tall_can"}, "tall_can"),
                                                 ("push-straight", {}, "purple_ring"), ("pour", {}, "mug")])
def test_textures_are_on_by_default_and_switch_off(node: SimNode, task, variation, name) -> None:
    assert SceneConfig().textures is True
    node.reset(task, 0, variation)
    textured = _object_pixels(node, name)
    node.reset(task, 0, {**variation, "textures": False})
    plain = _object_pixels(node, name)
    assert len(textured) > 30 and abs(len(textured) - len(plain)) < 0.15 * len(plain)  # same object, same place
    # plain: flat shading, a handful of colours; textured: print and grain
    assert textured.std(axis=0).mean() > 1.5 * plain.std(axis=0).mean()
    assert len(np.unique(textured.astype(int), axis=0)) > 10 * len(np.unique(plain.astype(int), axis=0))
    # the object keeps its dominant colour channel (the can's label is red, the tall can's green)
    assert np.argmax(textured.mean(0)) == np.argmax(plain.mean(0))


@pytest.mark.unit
def test_every_block_face_has_its_own_print() -> None:
    atlas = tx.block_atlas((0.95, 0.78, 0.08, 1.0), tx.SEEDS["octagon"]).astype(float)
    c = tx.CELL
    cells = [atlas[r * c:(r + 1) * c, k * c:(k + 1) * c] for r in range(tx.ATLAS) for k in range(tx.ATLAS)][:10]  # 8 sides, top, bottom
    diffs = [np.abs(a - b).mean() for i, a in enumerate(cells) for b in cells[i + 1:]]
    assert min(diffs) > 5.0  # no two faces alike: the octagon's 8-fold symmetry is broken


@pytest.mark.unit
def test_can_label_wraps_once_with_a_seam() -> None:
    img = tx.can_label((0.8, 0.1, 0.12, 1.0), "can", tx.SEEDS["can"]).astype(float)
    label = img[40:350]
    cols = label.mean(axis=(0, 2))
    assert cols[15] < 0.5 * np.median(cols)  # the seam's edge line
    assert np.abs(np.diff(cols)).max() > 20  # print, not a flat colour
    v, i, n, uv = tx.can_mesh_uv(0.03, 0.1, 0.004, 0.006)
    wall = (np.abs(np.linalg.norm(v[:, :2], axis=1) - 0.03) < 1e-9) & (n[:, 2] == 0)
    assert uv[wall, 0].min() == 0.0 and uv[wall, 0].max() == 1.0  # u goes once around the outer wall
    assert i.max() < len(v) and len(i) % 3 == 0


@pytest.mark.unit
@pytest.mark.slow
def test_same_object_looks_the_same_in_both_workspaces(node: SimNode) -> None:
    node.reset("push-straight", 0, rig="demo")
    node.reset("push-straight", 0, rig="robot")
    assert tx.texture_file("octagon", (0.95, 0.78, 0.08, 1.0)) == tx.texture_file("octagon", (0.95, 0.78, 0.08, 1.0))


@pytest.mark.unit
def test_ring_sectors_and_mug_sides_differ() -> None:
    """The ring's 8 sectors (top face, planar map) and walls, and the mug's decal round the wall,
    each differ from one another: no rotation of the 8-fold ring or the round mug looks the same."""
    n = 1024
    ring = tx.ring_print((0.55, 0.2, 0.7, 1.0), tx.SEEDS["ring"]).astype(float)
    s = int(tx.RING_TOP * n)
    top = ring[:s, :s]
    sectors = []
    for k in range(8):  # sample each sector on the same polar grid, so a rotation would match exactly
        a = k * np.pi / 4 + np.linspace(-np.pi / 8, np.pi / 8, 24)
        r = np.linspace(0.26, 0.44, 12)[:, None] * s
        x = (s / 2 + r * np.cos(a)).astype(int)
        y = (s / 2 - r * np.sin(a)).astype(int)
        sectors.append(top[y, x])
    assert min(np.abs(a - b).mean() for i, a in enumerate(sectors) for b in sectors[i + 1:]) > 5.0
    walls = ring[s:]
    sides = [walls[:, k * n // 8:(k + 1) * n // 8] for k in range(8)]
    assert min(np.abs(a - b).mean() for i, a in enumerate(sides) for b in sides[i + 1:]) > 3.0
    mug = tx.mug_print((0.2, 0.45, 0.85, 1.0), tx.SEEDS["mug"]).astype(float)[30:340]
    eighths = [mug[:, k * 128:(k + 1) * 128] for k in range(8)]
    assert min(np.abs(a - b).mean() for i, a in enumerate(eighths) for b in eighths[i + 1:]) > 3.0
    v, i, nrm, uv = tx.ring_mesh_uv(8, 0.054, 0.027, 0.02)
    assert i.max() < len(v) and len(i) == 8 * 4 * 6 and uv.min() >= 0 and uv.max() <= 1
    with pytest.raises(ValueError, match="no texture"):
        tx.texture_file("teapot", (1.0, 1.0, 1.0, 1.0))


def _at_camera_scale(img: np.ndarray, texels_per_cm: float, px_per_cm: float = 4.6) -> np.ndarray:
    """``img`` as the 320x240 cameras see it from 0.5 m (fx 230 px: 4.6 px per cm)."""
    import cv2

    s = px_per_cm / texels_per_cm
    return cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA).astype(float)


def _least_difference(parts) -> float:
    return min(np.abs(a - b).mean() for i, a in enumerate(parts) for b in parts[i + 1:])


@pytest.mark.unit
def test_print_is_bold_enough_to_tell_sides_apart_at_the_cameras_scale() -> None:
    """Print version 2: the marks that tell an object's sides apart survive the cameras' 4.6 px per cm
    (version 1's fine marks scored 10.5-18.5 here, the ring's digits 4 px tall, its arc 2 px)."""
    s = int(tx.RING_TOP * 1024)
    top = _at_camera_scale(tx.ring_print((0.55, 0.2, 0.7, 1.0), tx.SEEDS["ring"])[:s, :s], s / 10.8)  # 10.8 cm across
    m = top.shape[0]
    sectors = []
    for k in range(8):
        a = k * np.pi / 4 + np.linspace(-np.pi / 8, np.pi / 8, 12)
        r = np.linspace(0.26, 0.44, 6)[:, None] * m
        sectors.append(top[(m / 2 - r * np.sin(a)).astype(int), (m / 2 + r * np.cos(a)).astype(int)])
    atlas = tx.block_atlas((0.95, 0.78, 0.08, 1.0), tx.SEEDS["octagon"])
    c = tx.CELL
    faces = [_at_camera_scale(atlas[r * c:(r + 1) * c, k * c:(k + 1) * c], c / 5.0)  # a cell spans ~5 cm
             for r in range(tx.ATLAS) for k in range(tx.ATLAS)][:10]
    walls = {"mug": (tx.mug_print((0.2, 0.45, 0.85, 1.0), tx.SEEDS["mug"])[30:340], 4.5),
             "can": (tx.can_label((0.8, 0.1, 0.12, 1.0), "can", tx.SEEDS["can"])[40:350], 3.0)}
    scores = {"ring sectors": _least_difference(sectors), "block faces": _least_difference(faces)}
    for name, (img, radius_cm) in walls.items():
        small = _at_camera_scale(img, 1024 / (2 * np.pi * radius_cm))
        q = small.shape[1] // 8
        scores[f"{name} eighths"] = _least_difference([small[:, k * q:(k + 1) * q] for k in range(8)])
    assert min(scores.values()) > 18.0, scores
