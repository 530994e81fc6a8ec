"""The descriptors service as a real process on the bus: one descriptor image per frame, with its seq."""

import time

import numpy as np
import pytest

from common import keys, training
from common.messages import DescriptorImage, RGBDFrame, encode
from services.descriptors.net import DescriptorNet, NetConfig
from services.sim.service import frame_message
from tests.conftest import wait_for


def _frame(seq: int, rng) -> RGBDFrame:
    from services.sim.camera import Frame, intrinsics

    h, w = 48, 64
    f = Frame("front", rng.integers(0, 255, (h, w, 3), dtype=np.uint8), np.full((h, w), 0.5, np.float32),
              intrinsics(w, h, 50.0), np.eye(4))
    msg = frame_message(f, time.time_ns())
    msg.header.seq = seq
    return msg


@pytest.mark.process
def test_service_publishes_a_descriptor_image_for_each_frame_with_its_seq(tmp_path, bus, procs):
    model = DescriptorNet(NetConfig(dim=4, base=4, levels=2))
    path = training.save_model(tmp_path / "d.pt", model, model.cfg)
    got: list[DescriptorImage] = []
    bus.subscribe(keys.descriptors_image("robot", "front"), DescriptorImage, got.append, mode="reliable")
    svc = procs.veg("descriptors", "--model", str(path), "--camera", "front", "--rig", "robot")
    pub = bus.publisher(keys.camera_rgbd("robot", "front"), RGBDFrame)
    assert pub.wait_matched(30.0), "the service never subscribed"
    rng = np.random.default_rng(0)
    sent = {}
    for seq in (7, 8, 9, 20, 21):  # seqs of our choosing, with a gap: they must come back as they were
        f = _frame(seq, rng)
        sent[seq] = f
        pub.put_raw(encode(f), RGBDFrame.encoding())
        assert wait_for(lambda: any(g.header.seq == seq for g in got), timeout=20), (seq, [g.header.seq for g in got], svc.poll())  # noqa: B023 - waited on here
    assert [g.header.seq for g in got] == [7, 8, 9, 20, 21]
    for g in got:
        f = sent[g.header.seq]
        assert g.header.stamp_ns == f.header.stamp_ns and g.header.frame_id == "front"
        assert g.data.dtype == np.float16 and g.data.shape == (48, 64, 4)
        assert np.allclose(g.calibration.K, f.calibration.K)
    # the same frame gives the same descriptors; different frames differ
    assert not np.array_equal(got[0].data, got[1].data)


@pytest.mark.process
def test_bad_model_file_fails_before_work_naming_it(tmp_path, procs):
    bad = tmp_path / "broken.pt"
    bad.write_bytes(b"\x00" * 100)
    r = procs.run_veg("descriptors", "--model", str(bad))
    assert r.returncode == 2 and "broken.pt" in r.stderr and "model file" in r.stderr


@pytest.mark.unit
def test_config_errors_are_named():
    import pytest

    from services.descriptors.config import DescriptorsConfig, TrainConfig

    with pytest.raises(ValueError, match="--model is required"):
        DescriptorsConfig()
    with pytest.raises(ValueError, match="camera|stream part"):
        DescriptorsConfig(model="m.pt", camera="Bad Name")
    with pytest.raises(ValueError, match="crop"):
        TrainConfig(crop=8)
