"""The node's chain with a stand-in detector: lift, live filter, last known location, grasp events."""

from __future__ import annotations

import numpy as np
import pytest

from common.messages import CameraCalibration, Header, RawImage, RGBDFrame
from common.pinhole import project
from services.hands.config import HandsConfig
from services.hands.node import HandsNode, parse_demonstration
from services.sim.camera import intrinsics, look_at

pytestmark = pytest.mark.unit

K = intrinsics(320, 240, 50.0)
T = look_at((0.38, 0.14, 0.38), (-0.03, 0.0, 0.03))


def hand_at(t: int, aperture: float) -> np.ndarray:
    grip = np.array([0.0, 0.01 * t, 0.05])
    return np.stack([grip + [-0.09, 0, 0.08], grip + [-aperture / 2, 0, 0], grip + [aperture / 2, 0, 0]])


def scene(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RGB, and depth far away except 5x5 patches at the keypoints holding their true depth."""
    uv, z = project(pts, K, T)
    depth = np.full((240, 320), 2.0, np.float32)
    for (u, v), zk in zip(np.round(uv).astype(int), z):
        depth[v - 2:v + 3, u - 2:u + 3] = zk
    return np.zeros((240, 320, 3), np.uint8), depth


class Oracle:
    """Stand-in detector that returns given pixels (a test double: the real ones are tested elsewhere)."""

    name = "oracle"
    names = ("wrist", "thumb_tip", "index_tip")

    def __init__(self) -> None:
        self.next: tuple[np.ndarray, np.ndarray] | None = None

    def detect(self, rgb, depth):
        uv, conf = self.next
        return uv, conf, np.zeros(3), float("nan")


APERTURES = [0.09] * 5 + [0.08, 0.06, 0.06, 0.06, 0.06, 0.079, 0.06, 0.06] + [0.085, 0.09, 0.09, 0.09, 0.09]


@pytest.mark.parametrize("dwell, expected", [(1, [(6, "grasp"), (13, "release")]),
                                             # the default: known once 3 measurements agree (t = 8 is hidden: unknown)
                                             (3, [(9, "grasp"), (15, "release")])])
def test_live_node_events_and_last_known_location(dwell, expected):
    be = Oracle()
    node = HandsNode(HandsConfig(smooth_alpha=1.0, grasp_dwell=dwell), be)
    events = []
    for t, a in enumerate(APERTURES):
        pts = hand_at(t, a)
        rgb, depth = scene(pts)
        uv, _ = project(pts, K, T)
        hidden = t == 8
        be.next = (uv, np.zeros(3) if hidden else np.ones(3))
        f = RGBDFrame(header=Header(t, "front", 500 + t), color=RawImage.of(rgb, "rgb8"),
                      depth=RawImage.of((depth * 1000).astype(np.uint16), "16UC1"),
                      calibration=CameraCalibration.pinhole(K, 320, 240, T))
        msg = node.process(f)
        assert msg.header.seq == 500 + t
        if hidden:
            assert msg.stale.all() and not msg.detected and np.isnan(msg.aperture)
            assert np.allclose(msg.xyz, hand_at(7, APERTURES[7]), atol=4e-3)  # the last known location
        else:
            assert not msg.stale.any() and np.allclose(msg.xyz, pts, atol=4e-3)
            assert abs(msg.aperture - a) < 4e-3
        if msg.event:
            events.append((t, msg.event))
    assert events == expected


def test_parse_demonstration_smooths_and_finds_the_events():
    frames, uvs = [], []
    rng = np.random.default_rng(0)
    for t, a in enumerate(APERTURES):
        pts = hand_at(t, a)
        uv, _ = project(pts, K, T)
        uvs.append(uv + rng.normal(0, 0.3, uv.shape))
        frames.append((*scene(pts), K, T))

    class Replay(Oracle):
        def detect(self, rgb, depth):
            return uvs.pop(0), np.ones(3), np.zeros(3), float("nan")

    demo = parse_demonstration(Replay(), frames, HandsConfig())
    # Savitzky-Golay (window 5) softens the aperture's steps: each event within a step of the truth
    assert [e for _, e in demo.events] == ["grasp", "release"]
    assert abs(demo.events[0][0] - 6) <= 1 and abs(demo.events[1][0] - 13) <= 1
    truth = np.stack([hand_at(t, a) for t, a in enumerate(APERTURES)])
    assert np.median(np.linalg.norm(demo.point("wrist") - truth[:, 0], axis=1)) < 0.004


def test_a_hidden_tip_gives_no_aperture_in_a_recorded_demonstration():
    """Replays pour seed 2's failure: the can hides the tips for most of the demo while the hand
    holds it (true aperture 7.2 cm all along). The detector's aperture head reads ~7 cm wherever
    it finds the tips; its lifted tips are further apart (the hidden thumb's depth is a guess).
    The tips' smoothed positions through the gap are no aperture: a release read from them
    (the old rule) is spurious."""
    n = 21
    seen = np.zeros(n, bool)
    seen[[0, 1, 2, 3, 12, 15, 20]] = True  # where the tips were found (as in the bench's pour seed 2)
    head = np.array([0.071, 0.069, 0.068, 0.073] + [np.nan] * 8 + [0.070, np.nan, np.nan, 0.071] + [np.nan] * 4 + [0.070])
    frames, replies = [], []
    for t in range(n):
        pts = hand_at(t, 0.072)
        uv, _ = project(pts, K, T)
        uv[1, 0] -= 25.0 + 2.0 * t  # the thumb as the detector places it: wide of the true one, drifting
        frames.append((*scene(pts), K, T))
        replies.append((uv, np.ones(3) if seen[t] else np.array([1.0, 0.0, 0.0]), np.zeros(3), head[t]))

    class Replay(Oracle):
        def detect(self, rgb, depth):
            return replies.pop(0)

    demo = parse_demonstration(Replay(), frames, HandsConfig())
    assert demo.events == [] and set(demo.states) == {"closed"}
    assert np.nanmax(demo.apertures) < 0.074
    assert not demo.ok[~seen, 1].any()  # the gap's tips were not measured ...
    # ... and the distance of the smoothed tips there is wide open: what the old rule read as a release
    wide = [np.linalg.norm(x[1] - x[2]) for x in demo.xyz[~seen]]
    assert max(wide) > 0.084
