"""Pose-canonical turns: pixels round-trip, the table's +x axis points right, the canvas is a camera."""

import numpy as np
import pytest

from common.canonical import table_x_angle, turn_by, turn_for
from common.pinhole import project

K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])


def look(eye, at, roll):
    z = (at - eye) / np.linalg.norm(at - eye)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    T[:3, 3] = eye
    return T


@pytest.mark.unit
def test_pixels_round_trip_and_the_image_moves_with_them():
    rng = np.random.default_rng(0)
    img = np.zeros((240, 320), np.uint8)
    img[99:102, 199:202] = 255  # a 3x3 dot: nearest sampling may skip a lone pixel
    for a in rng.uniform(-np.pi, np.pi, 8):
        t = turn_by(a, img.shape)
        uv = rng.uniform(0, 319, (40, 2))
        assert np.abs(t.back(t.pixels(uv)) - uv).max() <= 0.5  # the bound; it is exact to 1e-12
        assert np.abs(t.back(t.pixels(uv)) - uv).max() < 1e-9
        u, v = np.rint(t.pixels(np.array([200.0, 100.0]))).astype(int)
        turned = t.image(img, nearest=True)
        assert turned[v - 1:v + 2, u - 1:u + 2].max() == 255  # the bright pixel landed where its coordinates say
        # the whole frame fits on the canvas
        corners = t.pixels(np.array([[0, 0], [319, 0], [0, 239], [319, 239]], float))
        assert corners.min() >= -0.5 and (corners.max(0) <= np.array(t.size) - 0.5).all()


@pytest.mark.unit
def test_the_table_x_axis_points_right_on_the_canvas_and_the_canvas_is_a_rolled_camera():
    rng = np.random.default_rng(1)
    for _ in range(6):
        T = look(np.array([0.3, -0.2, 0.4]) + rng.uniform(-0.1, 0.1, 3), np.zeros(3), rng.uniform(-3, 3))
        t = turn_for(K, T, (240, 320))
        K2, T2 = t.camera(K, T)
        P = np.c_[rng.uniform(-0.1, 0.1, (20, 2)), np.zeros(20)]
        a, _ = project(P, K, T)
        b, _ = project(P, K2, T2)
        assert np.abs(t.pixels(a) - b).max() < 1e-6
        assert abs(table_x_angle(K2, T2, (t.size[1], t.size[0]))) < 1e-6
        # a roll of the camera changes the frame but not the canonical view's direction
        T_rolled = T.copy()
        T_rolled[:3, :3] = T[:3, :3] @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
        t2 = turn_for(K, T_rolled, (240, 320))
        # (a quarter turn apart, up to the principal point's half pixel off the image centre)
        assert abs(np.angle(np.exp(1j * (t2.angle - t.angle + np.pi / 2)))) < 0.01


@pytest.mark.unit
def test_non_square_pixels_are_refused():
    t = turn_by(0.3, (240, 320))
    with pytest.raises(ValueError, match="square pixels"):
        t.camera(np.array([[300.0, 0, 160], [0, 250, 120], [0, 0, 1]]), np.eye(4))
