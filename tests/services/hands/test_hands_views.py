"""The demonstration camera's viewpoint range the hand is trained and benched over (services/hands/data.py)."""

import math

import numpy as np
import pytest

from services.hands.data import (VIEW_AZIMUTH_DEG, VIEW_DISTANCE_M, VIEW_ELEVATION_DEG, hemisphere_camera, random_variation,
                                 view_pose)
from services.sim.api import SceneConfig

pytestmark = pytest.mark.unit


def _spherical(pose, base):
    d = np.asarray(pose.eye) - np.asarray(pose.target)
    b = np.asarray(base.eye) - np.asarray(base.target)
    az = math.degrees(math.atan2(d[1], d[0]) - math.atan2(b[1], b[0]))
    return float(np.linalg.norm(d)), math.degrees(math.asin(d[2] / np.linalg.norm(d))), (az + 180) % 360 - 180


def test_view_pose_is_distance_elevation_and_azimuth_about_the_default_cameras_target():
    base = SceneConfig().demo_camera
    r, el, az = _spherical(base, base)
    again = view_pose(r, el, 0.0)
    assert np.allclose(again.eye, base.eye) and again.target == base.target  # the default is a point of the range
    assert 0.3 <= r <= 0.6 and 30 <= el <= 70
    for d, e, a in ((0.3, 30.0, -60.0), (0.6, 70.0, 60.0), (0.45, 50.0, 10.0)):
        assert _spherical(view_pose(d, e, a), base) == pytest.approx((d, e, a))


def test_drawn_cameras_cover_the_range_and_stay_inside_it():
    base = SceneConfig().demo_camera
    rng = np.random.default_rng(0)
    got = np.array([_spherical(hemisphere_camera(rng), base) for _ in range(400)])  # the target moves up to 3 cm: a little slack
    assert got[:, 0].min() > VIEW_DISTANCE_M[0] - 0.06 and got[:, 0].max() < VIEW_DISTANCE_M[1] + 0.06
    assert got[:, 1].min() > VIEW_ELEVATION_DEG[0] - 6 and got[:, 1].max() < VIEW_ELEVATION_DEG[1] + 6
    assert np.abs(got[:, 2]).max() < VIEW_AZIMUTH_DEG + 8 and got[:, 2].min() < -45 and got[:, 2].max() > 45


def test_without_a_wide_share_the_random_stream_is_unchanged():
    # the bench's held-out scenes and earlier training data come from random_variation(rng) as it was
    a = random_variation(np.random.default_rng(5))
    b = random_variation(np.random.default_rng(5), wide_share=0.0)
    assert a == b
    wide = [random_variation(np.random.default_rng(s), wide_share=1.0).demo_camera for s in range(20)]
    assert all(_spherical(c, SceneConfig().demo_camera)[0] <= VIEW_DISTANCE_M[1] + 0.06 for c in wide)
