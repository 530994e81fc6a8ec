"""The TCN baseline's network and training, without the simulator: the spatial softmax, unit
embeddings, the triplets' draw, training that separates moments, the model file, the targets of a
recording, and the cost the controller applies."""

import numpy as np
import pytest
import torch

from common.messages import CameraCalibration, Header, RawImage, RGBDFrame, encode
from common.recording.sink import McapSink
from services.tcn.net import TRUNK_CHANNELS, SpatialSoftmax, TcnHead, TcnModel, TcnNetConfig
from services.tcn.train import _loss, triplet_accuracy, triplets

pytestmark = pytest.mark.unit


def test_the_spatial_softmax_finds_each_channels_peak():
    x = torch.full((1, 2, 5, 9), -50.0)
    x[0, 0, 0, 8] = 50.0  # top right
    x[0, 1, 2, 4] = 50.0  # the centre
    out = SpatialSoftmax()(x)[0]
    assert torch.allclose(out, torch.tensor([1.0, 0.0, -1.0, 0.0]), atol=1e-4)  # x of both channels, then y


def test_triplets_pair_two_views_of_a_moment_against_a_distant_one():
    idx = triplets((3, 10, 3), 2000, 3, np.random.default_rng(0))
    a, p, n = idx[:, 0], idx[:, 1], idx[:, 2]
    assert np.all(a[:, :2] == p[:, :2]) and np.all(a[:, 2] != p[:, 2])  # same sequence and step, another view
    assert np.all(n[:, 0] == a[:, 0]) and np.all(n[:, 2] == a[:, 2]) and np.all(np.abs(n[:, 1] - a[:, 1]) >= 3)
    assert idx[..., 1].min() >= 0 and idx[..., 1].max() <= 9 and len(np.unique(n[:, 1])) == 10


def test_training_the_head_separates_moments_seen_from_two_views():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    N, T1, V = 2, 12, 2
    moments = rng.normal(size=(N, T1, 1, TRUNK_CHANNELS, 4, 5))  # what the trunk sees of each moment ...
    views = 1.0 * rng.normal(size=(1, 1, V, TRUNK_CHANNELS, 4, 5))  # ... and of each camera, as different
    feats = torch.tensor(moments + views + 0.2 * rng.normal(size=(N, T1, V, TRUNK_CHANNELS, 4, 5)), dtype=torch.float32)
    head = TcnHead(TcnNetConfig(dim=8, channels=16))
    z = head(feats[0, :, 0])
    assert z.shape == (T1, 8) and torch.allclose(z.norm(dim=1), torch.ones(T1), atol=1e-5)
    before = triplet_accuracy(head, feats, 3)
    opt = torch.optim.Adam(head.parameters(), 1e-2)
    for _ in range(300):
        idx = triplets((N, T1, V), 32, 3, rng)
        loss = _loss(head, torch.stack([feats[idx[:, k, 0], idx[:, k, 1], idx[:, k, 2]] for k in range(3)], 1), 0.2)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = triplet_accuracy(head.eval(), feats, 3)
    assert after > 0.95 and before < 0.5, (before, after)


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    torch.manual_seed(1)
    path = tmp_path_factory.mktemp("tcn") / "tcn.pt"
    m = TcnModel(TcnHead(TcnNetConfig()), TcnNetConfig(), {"task": "push-straight", "sequences": {"demo": 5, "robot": 5}, "views": 3})
    m.save(path)
    return m, path


def test_a_saved_model_embeds_as_before_and_a_bad_file_is_named(model, tmp_path):
    m, path = model
    frames = np.random.default_rng(2).integers(0, 255, (3, 240, 320, 3), dtype=np.uint8)
    z = m.embed(frames)
    again = TcnModel.load(path)
    assert z.shape == (3, 32) and np.allclose(again.embed(frames), z, atol=1e-5) and again.sha == m.sha and len(m.sha) == 64
    assert "task push-straight, 5 + 5 videos x 3 views" in again.describe()
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a model")
    with pytest.raises(ValueError, match="bad.pt: not a readable model file"):
        TcnModel.load(bad)
    with pytest.raises(ValueError, match="no such model file"):
        TcnModel.load(tmp_path / "none.pt")


def test_the_targets_are_the_frames_nearest_each_steps_time(model, tmp_path):
    from services.tcn.node import demo_embeddings

    m, _ = model
    rng = np.random.default_rng(3)
    imgs = rng.integers(0, 255, (9, 240, 320, 3), dtype=np.uint8)
    rec = tmp_path / "demo.mcap"
    key = "veg/demo/camera/front/rgbd"
    with McapSink(rec) as sink:
        for i, img in enumerate(imgs):  # 5 frames per 0.4 s step, stamped from 1 s on
            stamp = 1_000_000_000 + i * 80_000_000
            f = RGBDFrame(header=Header(stamp, "front_optical", i), color=RawImage.of(img, "rgb8"),
                          depth=RawImage.of(np.zeros((240, 320), np.uint16), "16UC1"),
                          calibration=CameraCalibration.pinhole(np.eye(3), 320, 240, np.eye(4)))
            sink.write(key, encode(f), RGBDFrame.encoding(), stamp)
    w = demo_embeddings(m, rec, 2, 0.4)
    assert np.allclose(w, m.embed(imgs[[0, 5]]), atol=1e-5)
    with pytest.raises(ValueError, match="no frames on veg/demo/camera/side/rgbd"):
        demo_embeddings(m, rec, 2, 0.4, camera="side")
