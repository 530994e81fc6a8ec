"""The hands service as a real process: frames in over the bus, keypoints out with the frame's header."""

from __future__ import annotations

import time

import numpy as np
import pytest

from common import keys
from common.messages import CameraCalibration, Header, HandKeypoints, RawImage, RGBDFrame, decode, encode
from common.training import save_model
from services.hands.config import HandsConfig
from services.hands.net import HandKeypointNet, NetSettings
from services.hands.node import HandsNode
from services.sim.camera import intrinsics, look_at
from tests.conftest import wait_for


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    """An untrained network: the wiring does not need accuracy (the bench measures that)."""
    import torch

    torch.manual_seed(0)
    s = NetSettings()
    return save_model(tmp_path_factory.mktemp("m") / "hands.pt", HandKeypointNet(s), s)


def frame(seq: int, w: int = 320, h: int = 240, calib_w: int | None = None) -> RGBDFrame:
    rng = np.random.default_rng(seq)
    rgb = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    depth = np.full((h, w), 600, np.uint16)
    cal = CameraCalibration.pinhole(intrinsics(w, h, 50.0), calib_w or w, h, look_at((0.38, 0.14, 0.38), (-0.03, 0, 0.03)))
    return RGBDFrame(header=Header(time.time_ns(), "front", seq), color=RawImage.of(rgb, "rgb8"),
                     depth=RawImage.of(depth, "16UC1"), calibration=cal)


@pytest.mark.unit
@pytest.mark.slow
def test_node_keeps_the_frame_header_and_names_a_bad_frame(model_file):
    node = HandsNode(HandsConfig(model=str(model_file), min_confidence=0.0))
    msg = node.process(frame(41))
    assert msg.header.seq == 41 and msg.header.frame_id == "front"
    assert msg.keypoint_names == ["wrist", "thumb_tip", "index_tip"] and msg.uv.shape == (3, 2)
    inside = (msg.uv[:, 0] > -0.5) & (msg.uv[:, 0] < 319.5) & (msg.uv[:, 1] > -0.5) & (msg.uv[:, 1] < 239.5)
    # confidence threshold 0: every keypoint in the image is lifted (depth 0.6 m), the others are not
    assert np.array_equal(np.all(np.isfinite(msg.xyz), axis=1), inside)
    assert np.array_equal(msg.stale.astype(bool), ~inside)
    decode(encode(msg), HandKeypoints).validate()
    with pytest.raises(ValueError, match="calibration is for 300x240"):
        node.process(frame(42, calib_w=300))


@pytest.mark.process
def test_service_publishes_with_the_source_frames_seq(bus, procs, model_file):
    got: list[HandKeypoints] = []
    bus.subscribe(keys.hands_keypoints("demo", "front"), HandKeypoints, got.append, mode="reliable")
    svc = procs.veg("hands", "--rig", "demo", "--model", str(model_file))
    assert wait_for(lambda: ("demo", "hands") in {(t.rig, t.service) for t in bus.alive(timeout=0.3)}, 60), svc.poll()
    pub = bus.publisher(keys.camera_rgbd("demo", "front"), RGBDFrame, reliable=True)
    assert pub.wait_matched(20.0), "the hands service never subscribed to the camera key"
    time.sleep(0.2)
    sent = [1000, 1007, 1013]
    for seq in sent[:2]:
        pub.put_raw(encode(frame(seq)), RGBDFrame.encoding())
        assert wait_for(lambda: got and got[-1].header.seq == seq, 30), [m.header.seq for m in got]  # noqa: B023 - waited on here
    pub.put_raw(encode(frame(1010, calib_w=300)), RGBDFrame.encoding())  # unreadable: dropped, service goes on
    pub.put_raw(b"\x00garbage", RGBDFrame.encoding())  # malformed: counted and dropped by the subscription
    time.sleep(0.3)
    pub.put_raw(encode(frame(sent[2])), RGBDFrame.encoding())
    assert wait_for(lambda: got and got[-1].header.seq == sent[2], 30), [m.header.seq for m in got]
    assert [m.header.seq for m in got] == sent  # the source's numbers, not the publisher's own count
    assert svc.poll() is None
    assert all(m.camera == "front" and m.backend == "sim" and len(m.confidence) == 3 for m in got)


@pytest.mark.process
def test_missing_model_file_fails_before_work(procs, tmp_path):
    r = procs.run_veg("hands", "--model", str(tmp_path / "none.pt"), timeout=60)
    assert r.returncode == 2 and "none.pt: no such model file" in r.stderr
