"""XFeat from its installed package: every tensor used, the network written here computes what the
package's own network computes, its features match a turned and scaled image (a random network's do
not), and the descriptor net built on it."""

import importlib.util

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from services.descriptors import xfeat
from services.descriptors.net import DescriptorNet, NetConfig, describe, describe_at


def _loaded() -> xfeat.XFeatNet:
    net = xfeat.XFeatNet().eval()
    xfeat.load_weights(net)
    return net


@pytest.mark.unit
def test_the_package_file_is_used_whole_with_exact_shapes():
    model = xfeat.XFeatNet()
    info = xfeat.load_weights(model)
    state = torch.load(xfeat.weights_path(), map_location="cpu", weights_only=True)
    assert info["sha256"] == xfeat.WEIGHTS_SHA256
    assert info["used"] == len(state) == len(model.state_dict()) == 122
    for k, v in model.state_dict().items():
        assert torch.equal(v, state[k]), k


@pytest.mark.unit
def test_a_misshapen_or_foreign_file_is_refused(tmp_path):
    state = torch.load(xfeat.weights_path(), map_location="cpu", weights_only=True)
    state["block2.0.layer.0.weight"] = torch.zeros(24, 8, 3, 3)
    bad = tmp_path / "bad.pt"
    torch.save(state, bad)
    with pytest.raises(ValueError, match="sha256"):
        xfeat.load_weights(xfeat.XFeatNet(), bad)
    with pytest.raises(ValueError, match="shapes differ.*block2.0.layer.0.weight"):
        xfeat.load_weights(xfeat.XFeatNet(), bad, check_sha=False)
    del state["skip1.1.weight"]
    state["extra.weight"] = torch.zeros(1)
    torch.save(state, bad)
    with pytest.raises(ValueError, match="lacks.*skip1.1.weight.*no place for.*extra.weight"):
        xfeat.load_weights(xfeat.XFeatNet(), bad, check_sha=False)


@pytest.mark.unit
def test_the_network_written_here_computes_the_packages_own():
    """The package's ``model.py`` imports torch only: loaded by its path (the package itself is never
    imported), with the same file, it gives the same features, keypoint logits and reliability."""
    path = xfeat.weights_path().parents[1] / "model.py"
    spec = importlib.util.spec_from_file_location("xfeat_reference_model", path)
    ref_module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ref_module)
    ref = ref_module.XFeatModel().eval()
    ref.load_state_dict(torch.load(xfeat.weights_path(), map_location="cpu", weights_only=True))
    ours = _loaded()
    x = torch.rand(2, 3, 96, 128, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        feats, keypoints, heatmap = ref(x)
        grey = xfeat.XFeatNet.grey(x)
        _, fused = ours.taps(grey)
        assert torch.allclose(fused, feats, atol=1e-5)
        assert torch.allclose(ours.keypoint_logits(grey), keypoints, atol=1e-5)
        assert torch.allclose(ours.heatmap_head(fused), heatmap, atol=1e-6)


@pytest.mark.unit
def test_its_features_match_a_turned_and_scaled_image():
    """Nearest neighbours of the stride-8 features between a texture and the same texture turned 20
    degrees and scaled 0.9 land within one cell of the truth for most cells (0.76 measured); a randomly
    initialised XFeat's do not (0.06)."""
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur(rng.random((240, 320)).astype(np.float32), (0, 0), 3)
    tex = (tex - tex.min()) / np.ptp(tex)
    A = cv2.getRotationMatrix2D((160, 120), 20, 0.9)
    turned = cv2.warpAffine(tex, A, (320, 240), borderMode=cv2.BORDER_REFLECT)
    rows, cols = np.mgrid[0:30, 0:40]
    pix = np.stack([cols.ravel() * 8 + 4, rows.ravel() * 8 + 4], 1).astype(float)
    truth = pix @ A[:, :2].T + A[:, 2]
    inside = np.all((pix > 16) & (pix < (304, 224)) & (truth > 16) & (truth < (304, 224)), axis=1)

    def share(net):
        with torch.no_grad():
            f1, f2 = (F.normalize(net.taps(torch.from_numpy(im)[None, None])[1][0], dim=0).reshape(64, -1).T
                      for im in (tex, turned))
        best = (f1 @ f2.T).argmax(1).numpy()
        got = np.stack([best % 40 * 8 + 4, best // 40 * 8 + 4], 1)
        return float((np.linalg.norm(got - truth, axis=1)[inside] <= 8).mean())

    torch.manual_seed(0)
    assert share(_loaded()) > 0.6 > 0.2 > share(xfeat.XFeatNet().eval())


@pytest.mark.unit
def test_descriptor_net_on_xfeat_any_size_frozen_and_saved(tmp_path):
    from common import training

    net = DescriptorNet(NetConfig(dim=16, trunk="xfeat", frozen=True))
    assert net.trunk.weights["sha256"] == xfeat.WEIGHTS_SHA256
    assert not any(p.requires_grad for p in net.trunk.trunk.parameters())
    net.train()
    assert not net.trunk.trunk.training  # the package's batch statistics stay
    img = np.random.default_rng(0).integers(0, 255, (61, 83, 3), dtype=np.uint8)  # not multiples of 32: padded
    d = describe(net, img)
    assert d.shape == (61, 83, 16) and np.linalg.norm(d, axis=2).max() <= 1 + 1e-4  # unit vectors, read bilinearly
    at = describe_at(net, img, np.array([[5, 7], [60, 82]]))
    assert np.allclose(at, d[[5, 60], [7, 82]], atol=1e-5)
    path = training.save_model(tmp_path / "m.pt", net, net.cfg, training.TrainStats(), {})
    back = training.load_model(path, expect=DescriptorNet).model
    assert back.trunk.weights == {}  # read from the model file, not from the package again
    assert np.allclose(describe(back, img), d, atol=1e-5)


@pytest.mark.unit
def test_fine_tuning_trains_the_trunk_at_its_share_of_the_rate():
    net = DescriptorNet(NetConfig(dim=16, trunk="xfeat"))
    head, trunk = net.trunk.param_groups(1e-3, 0.1)
    assert trunk["lr"] == pytest.approx(1e-4) and head["lr"] == 1e-3
    assert sum(p.numel() for p in trunk["params"]) == sum(p.numel() for p in net.trunk.trunk.parameters())
    with pytest.raises(ValueError, match="88 trunk channels"):
        NetConfig(dim=16, trunk="xfeat", head=False)
    assert describe(DescriptorNet(NetConfig(dim=88, trunk="xfeat", head=False)), np.full((40, 48, 3), 90, np.uint8)).shape == (40, 48, 88)


@pytest.mark.unit
def test_a_foreign_weights_file_stops_training_before_any_work(tmp_path, monkeypatch, capsys):
    from services.descriptors import pretrained, train

    assert pretrained.check_weights("xfeat") == str(xfeat.weights_path())
    fake = tmp_path / "xfeat.pt"
    fake.write_bytes(b"not the weights")
    monkeypatch.setattr(xfeat, "weights_path", lambda: fake)
    with pytest.raises(ValueError, match="not the weights file"):
        pretrained.check_weights("xfeat")
    monkeypatch.setattr(train, "view_files", lambda views: [views])
    monkeypatch.setattr(train, "train_and_save", lambda cfg: pytest.fail("training started"))
    with pytest.raises(SystemExit) as e:
        train.main(["--views", "v.mcap", "--trunk", "xfeat"])
    assert e.value.code == 2 and "trunk xfeat" in capsys.readouterr().err
