"""The loss, a tiny training run, matching, model files."""

import numpy as np
import pytest
import torch

from common import training
from services.descriptors.config import TrainConfig
from services.descriptors.correspondence import sample_pairs
from services.descriptors.loss import contrastive, hinge
from services.descriptors.net import DescriptorNet, NetConfig, describe
from services.descriptors.node import best_matches
from services.descriptors.train import PairSampler, fit, make_batch


@pytest.mark.unit
def test_loss_parts():
    d = torch.zeros(3, 8, 8)
    d[0, :, 4:] = 1.0  # two regions 1.0 apart
    px = torch.tensor([[1, 1], [2, 6]])
    total, parts = contrastive(d, d.clone(), px, px, px, px.flip(0), torch.zeros((0, 2), dtype=torch.long))
    assert parts["match"] == 0.0  # identical descriptors at the matches
    assert parts["nonmatch_object"] == 0.0  # the non-matches are 1.0 apart: beyond the margin 0.5
    # hinge scaled by the number of hard negatives: one hard (distance 0.1) among 3 easy ones
    a = torch.zeros(4, 3)
    b = torch.tensor([[0.1, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]])
    assert float(hinge(a, b, 0.5)) == pytest.approx(0.4 ** 2)
    assert float(hinge(a[1:], b[1:], 0.5)) == 0.0  # no hard negative: 0, not 0/0


@pytest.mark.unit
@pytest.mark.slow
def test_flips_keep_pixels_on_their_matches(scene_views):
    """Mutation check of the augmentation's bookkeeping: after a 180-degree turn (and the shared
    brightness change) each matched pixel shows the colour it had (got = gain * colour + bias)."""
    views, *_ = scene_views
    rng = np.random.default_rng(3)
    pairs = sample_pairs(views[0], views[1], rng, 64, 10)
    for crop, flip in ((0, 1.0), (0, 0.0)):
        batch = make_batch(views[0], views[1], pairs, TrainConfig(crop=crop, background_p=0.0, flip_p=flip, canonical=False), rng)
        img = batch.images.permute(0, 2, 3, 1).numpy()
        for side, name in ((0, "match_a"), (1, "match_b")):
            q, orig = getattr(batch, name).numpy(), getattr(pairs, name)
            got, want = img[side][q[:, 0], q[:, 1]].reshape(-1), views[side].rgb[orig[:, 0], orig[:, 1]].reshape(-1)
            assert np.corrcoef(got, want.astype(float))[0, 1] > 0.99
            # and the unflipped image at the same coordinates would not (the turn is real)
            if flip:
                wrong = img[side][orig[:, 0], orig[:, 1]].reshape(-1)
                assert np.corrcoef(wrong, want.astype(float))[0, 1] < 0.9


@pytest.mark.train
def test_a_tiny_training_run_lowers_the_loss(scene_views):
    views, *_ = scene_views
    cfg = TrainConfig(steps=30, seconds=0, base=4, levels=2, crop=48, matches=32, nonmatches_per_match=20, lr=3e-3, seed=0,
                      loss="contrastive")
    model, stats = fit([views[:2]], cfg, progress=False)
    first, last = stats.first_last(10)
    assert stats.steps == 30
    assert last < 0.8 * first, (first, last)


@pytest.mark.unit
@pytest.mark.slow
def test_matching_an_image_with_itself_finds_the_same_pixels(scene_views):
    views, *_ = scene_views
    torch.manual_seed(0)
    model = DescriptorNet(NetConfig(dim=8, base=8, levels=3))
    d = describe(model, views[0].rgb)
    rng = np.random.default_rng(0)
    obj = np.argwhere(views[0].mask)
    pix = obj[rng.choice(len(obj), 100, replace=False)]
    found = best_matches(d, pix, d, views[0].mask)
    dist = np.linalg.norm(d[found[:, 0], found[:, 1]] - d[pix[:, 0], pix[:, 1]], axis=1)
    assert np.all(dist == 0)  # the nearest descriptor is the pixel's own (or an identical one)
    assert np.mean((found == pix).all(1)) > 0.9  # on textured objects it is the pixel itself
    shifted = best_matches(d, pix, np.roll(d, 3, axis=1), np.roll(views[0].mask, 3, axis=1))
    assert np.mean(((shifted - pix) == [0, 3]).all(1)) > 0.9  # a shifted image: matches shift with it


@pytest.mark.unit
def test_model_file_round_trip_and_bad_files(tmp_path):
    from services.descriptors.node import DescriptorsNode

    model = DescriptorNet(NetConfig(dim=4, base=4, levels=2))
    path = training.save_model(tmp_path / "d.pt", model, model.cfg)
    node = DescriptorsNode.from_file(str(path))
    assert node.dim == 4 and node.describe(np.zeros((24, 32, 3), np.uint8)).shape == (24, 32, 4)
    (tmp_path / "bad.pt").write_bytes(b"not a model")
    with pytest.raises(training.ModelFileError, match="bad.pt"):
        DescriptorsNode.from_file(str(tmp_path / "bad.pt"))


@pytest.mark.unit
@pytest.mark.slow
def test_net_config_and_trunks():
    with pytest.raises(ValueError, match="trunk"):
        NetConfig(trunk="vgg")
    r = DescriptorNet(NetConfig(trunk="resnet34", resnet_layers=(1, 1, 1, 1), resnet_width=8))
    assert r(torch.zeros(1, 3, 48, 64)).shape == (1, 3, 48, 64)  # back at the input resolution
    u = DescriptorNet(NetConfig())
    assert 0.45e6 < u.parameters_count() < 0.52e6  # the measured default: 4 levels x 16 channels
    assert u(torch.zeros(1, 3, 30, 50)).shape == (1, 3, 30, 50)  # odd sizes too


@pytest.mark.unit
def test_sampler_needs_two_views():
    with pytest.raises(ValueError, match="two views"):
        PairSampler([[]], TrainConfig())


@pytest.mark.unit
@pytest.mark.slow
def test_cropped_inference_describes_the_objects_and_leaves_the_rest_nan(scene_views):
    from services.descriptors.node import DescriptorsNode
    from services.sim.service import frame_message

    views, frames, *_ = scene_views
    torch.manual_seed(0)
    model = DescriptorNet(NetConfig(dim=3, base=4, levels=2))
    msg = frame_message(frames[0], 1)
    whole = DescriptorsNode(model).process(msg).data
    node = DescriptorsNode(model, crop_margin=16)
    r0, c0, r1, c1 = node.crop_box(msg)
    sent = node.process(msg)
    assert sent.data.shape[:2] == (r1 - r0, c1 - c0) and sent.origin.tolist() == [r0, c0]  # only the box on the wire
    cropped = sent.full()
    assert (r1 - r0) * (c1 - c0) < 0.6 * whole.shape[0] * whole.shape[1]  # less to compute and to send
    assert np.isnan(cropped[:r0]).all() and np.isnan(cropped[:, c1:]).all()
    obj = views[0].mask
    assert not np.isnan(cropped[obj]).any()  # every object pixel has a descriptor
    # inside, away from the crop's border (the net's receptive field), the same as the whole frame's
    inner = np.zeros_like(obj)
    inner[r0 + 8:r1 - 8, c0 + 8:c1 - 8] = True
    assert np.allclose(cropped[inner & obj], whole[inner & obj], atol=2e-2)
