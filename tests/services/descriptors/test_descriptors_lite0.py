"""EfficientNet-Lite0 from its installed package: every tensor used, sensible ImageNet classes on
rendered objects, and the descriptor net built on it (frozen or fine-tuned, pose-canonical)."""

import numpy as np
import pytest
import torch

from common import lite0
from services.descriptors.net import DescriptorNet, NetConfig, describe, describe_at

# ImageNet classes a person would accept for a rendered soda can: cylindrical containers
CYLINDERS = {686: "oil filter", 463: "bucket", 503: "cocktail shaker", 647: "measuring cup", 720: "pill bottle",
             504: "coffee mug", 968: "cup", 653: "milk can", 737: "pop bottle", 898: "water bottle", 756: "rain barrel",
             541: "drum", 876: "tub", 438: "beaker", 440: "beer bottle", 907: "wine bottle"}


@pytest.mark.unit
def test_the_package_file_is_used_whole_with_exact_shapes():
    model = lite0.Lite0(classifier=True)
    info = lite0.load_weights(model)
    state = torch.load(lite0.weights_path(), map_location="cpu", weights_only=True)
    assert info["sha256"] == lite0.WEIGHTS_SHA256 and info["unused"] == 0
    assert info["used"] == len(state) == len(model.state_dict()) == 296
    for k, v in model.state_dict().items():
        assert torch.equal(v, state[k]), k


@pytest.mark.unit
def test_a_misshapen_or_foreign_file_is_refused(tmp_path):
    state = torch.load(lite0.weights_path(), map_location="cpu", weights_only=True)
    state["_blocks.0._project_conv.weight"] = torch.zeros(8, 32, 1, 1)
    bad = tmp_path / "bad.pth"
    torch.save(state, bad)
    with pytest.raises(ValueError, match="sha256"):
        lite0.load_weights(lite0.Lite0(), bad)
    with pytest.raises(ValueError, match="shapes differ.*_blocks.0._project_conv"):
        lite0.load_weights(lite0.Lite0(), bad, check_sha=False)
    del state["_conv_stem.weight"]
    torch.save(state, bad)
    with pytest.raises(ValueError, match="no.*_conv_stem.weight"):
        lite0.load_weights(lite0.Lite0(), bad, check_sha=False)


@pytest.mark.unit
def test_block_strides_are_efficientnets():
    assert lite0.block_strides() == [2, 4, 4, 8, 8, 16, 16, 16, 16, 16, 16, 32, 32, 32, 32, 32]
    out = lite0.Lite0(last=4)(torch.zeros(1, 3, 240, 320), taps=(2, 4))
    assert [tuple(t.shape) for t in out] == [(1, 24, 60, 80), (1, 40, 30, 40)]


def _can_crops():
    import cv2

    from services.descriptors.collect import aim_point, camera_pose, move_wrist_camera
    from services.sim.node import SimNode

    crops = []
    with SimNode() as node:
        node.reset("pour", 0, {"textures": True}, rig="robot")
        for vp in ((0.35, 1.0, 0.2, 0.0), (0.4, 0.8, -0.5, 0.0)):
            move_wrist_camera(node, camera_pose(np.array(vp), aim_point("pour")))
            f = node.render("wrist", segmentation=True)
            rr, cc = np.nonzero(f.segmentation == dict(node.scene.names)["can"])
            s = int(max(np.ptp(rr), np.ptp(cc)) * 0.7) + 1
            r, c = int(rr.mean()), int(cc.mean())
            crop = f.rgb[max(r - s, 0):r + s, max(c - s, 0):c + s]
            crops.append(cv2.resize(crop, (224, 224), interpolation=cv2.INTER_AREA))
    return crops


@pytest.mark.unit
@pytest.mark.slow
def test_the_classifier_sees_a_cylindrical_container_in_a_rendered_can():
    """The checkpoint, read by this architecture with ImageNet's statistics, names a rendered can as
    some cylinder among its top 5 (a random network or a wrong layout would not), confidently."""
    model = lite0.Lite0(classifier=True).eval()
    lite0.load_weights(model)
    mean, std = torch.tensor(lite0.MEAN).view(1, 3, 1, 1), torch.tensor(lite0.STD).view(1, 3, 1, 1)
    rand = lite0.Lite0(classifier=True).eval()
    for crop in _can_crops():
        x = (torch.from_numpy(crop).permute(2, 0, 1)[None].float() / 255 - mean) / std
        with torch.no_grad():
            p, r = model.logits(x).softmax(1)[0], rand.logits(x).softmax(1)[0]
        top = set(p.topk(5).indices.tolist())
        assert top & set(CYLINDERS), [(i, float(p[i])) for i in p.topk(5).indices]
        assert float(p.max()) > 0.1 > float(r.max())


@pytest.mark.unit
def test_descriptor_net_on_lite0_frozen_and_saved(tmp_path):
    from common import training

    net = DescriptorNet(NetConfig(dim=16, trunk="lite0", frozen=True))
    assert not any(p.requires_grad for p in net.trunk.trunk.parameters())
    assert all(p.requires_grad for p in net.trunk.head.parameters())
    net.train()
    assert not net.trunk.trunk.training  # ImageNet's batch statistics stay
    img = np.random.default_rng(0).integers(0, 255, (60, 80, 3), dtype=np.uint8)
    d = describe(net, img)
    assert d.shape == (60, 80, 16)
    at = describe_at(net, img, np.array([[5, 7], [30, 41]]))
    assert np.allclose(at, d[[5, 30], [7, 41]], atol=1e-5)
    path = training.save_model(tmp_path / "m.pt", net, net.cfg, training.TrainStats(), {})
    back = training.load_model(path, expect=DescriptorNet).model
    assert back.trunk.weights == {}  # read from the model file, not from the package again
    assert np.allclose(describe(back, img), d, atol=1e-5)


@pytest.mark.unit
def test_no_head_gives_the_normalised_taps():
    with pytest.raises(ValueError, match="64 trunk channels"):
        NetConfig(dim=16, trunk="lite0", head=False)
    net = DescriptorNet(NetConfig(dim=64, trunk="lite0", head=False))
    d = describe(net, np.full((48, 64, 3), 120, np.uint8))
    assert d.shape == (48, 64, 64)
    assert np.allclose(np.linalg.norm(d[20, 30, :24]), 1, atol=0.05)


@pytest.mark.unit
def test_the_trainer_default_is_lite0_fine_tuned_on_pose_canonical_views():
    from services.descriptors.config import TrainConfig
    from services.descriptors.train import net_config

    cfg = net_config(TrainConfig())
    assert (cfg.trunk, cfg.canonical, cfg.frozen, cfg.head, cfg.dim) == ("lite0", True, False, True, 16)
    with pytest.raises(ValueError, match="canonical: needs crop"):
        TrainConfig(crop=0)


@pytest.mark.unit
@pytest.mark.slow
def test_canonical_training_views_are_rolled_cameras_whose_matches_still_hold(scene_views):
    """A turned view is a view of its own (the same camera rolled): the correspondences computed on
    two turned views land where the untouched views' correspondences, turned, land."""
    from common.canonical import turn_for
    from services.descriptors.correspondence import warp
    from services.descriptors.train import canonical_view

    views, *_ = scene_views
    a, b = views[0], views[3]  # the view from the other side: a large turn between them
    ca, cb = canonical_view(a), canonical_view(b)
    ta, tb = turn_for(a.K, a.T, a.depth.shape), turn_for(b.K, b.T, b.depth.shape)
    assert abs(ta.angle - tb.angle) > 0.5
    pix = np.argwhere(a.mask)[::15]
    got_b, ok = warp(pix, a, b)
    # the same points on the turned canvases
    pa = np.rint(ta.pixels(pix[:, ::-1].astype(float))[:, ::-1]).astype(int)
    keep = ca.mask[pa[:, 0], pa[:, 1]] & ok
    want = tb.pixels(got_b[keep][:, ::-1].astype(float))[:, ::-1]
    turned_b, ok2 = warp(pa[keep], ca, cb)
    assert ok2.mean() > 0.8
    assert np.median(np.linalg.norm(turned_b[ok2] - want[ok2], axis=1)) < 1.5
