"""Shared fixtures of the descriptors tests: wrist views of one static scene, rendered once."""

from __future__ import annotations

import numpy as np
import pytest

from services.descriptors.collect import aim_point, camera_pose, move_wrist_camera
from services.descriptors.correspondence import View, object_mask
from services.sim.node import SimNode

# (distance, elevation, azimuth, roll) of the views: two near ones, one from the other side
VIEWPOINTS = [(0.4, 1.0, 0.3, 0.0), (0.38, 0.9, 0.6, 0.3), (0.45, 1.1, -0.4, -0.2), (0.35, 0.8, 2.6, 0.5)]


@pytest.fixture(scope="session")
def scene_views():
    """(views with table-plane masks, frames with segmentation, body ids, object poses) of push-straight seed 0."""
    with SimNode() as node:
        node.reset("push-straight", 0)
        frames = []
        for vp in VIEWPOINTS:
            move_wrist_camera(node, camera_pose(np.array(vp), aim_point("push-straight")))
            frames.append(node.render("wrist", segmentation=True))
        bodies, poses = dict(node.scene.names), node.object_poses()
        robot = node.scene.robot.body
    views = [View(f.rgb, f.depth, f.K, f.T_table_camera) for f in frames]
    for v in views:
        v.mask = object_mask(v.depth, v.K, v.T)
    return views, frames, bodies, poses, robot
