"""Shared non-matches, the stride-2 net, several pairs per step."""

import numpy as np
import pytest
import torch

from services.descriptors.config import TrainConfig
from services.descriptors.correspondence import sample_pairs
from services.descriptors.loss import contrastive, contrastive_shared
from services.descriptors.net import DescriptorNet, NetConfig
from services.descriptors.train import PairSampler, fit, loss_fn, make_batch, net_config


@pytest.mark.unit
def test_shared_loss_is_the_per_match_loss_over_every_far_pair():
    """The matrix form gives what the per-match form gives for the same (match, non-match) terms."""
    g = torch.Generator().manual_seed(0)
    d_a, d_b = torch.randn(4, 20, 30, generator=g) * 0.3, torch.randn(4, 20, 30, generator=g) * 0.3
    ma = torch.randint(0, 20, (12, 2), generator=g)
    mb = torch.randint(0, 20, (12, 2), generator=g)
    obj, bg = torch.randint(0, 20, (40, 2), generator=g), torch.randint(0, 20, (30, 2), generator=g)
    total, parts = contrastive_shared(d_a, d_b, ma, mb, obj, bg, margin=0.5, min_px=5.0)
    # the same terms written out pair by pair for the per-match loss
    rows = {"o": [], "b": []}
    for i in range(len(ma)):
        for key, neg in (("o", obj), ("b", bg)):
            for n in neg:
                if torch.linalg.vector_norm((mb[i] - n).float()) >= 5.0:
                    rows[key].append((ma[i], n))
    na = torch.stack([a for a, _ in rows["o"]] + [a for a, _ in rows["b"]])
    ref, ref_parts = contrastive(d_a, d_b, ma, mb, na, torch.stack([n for _, n in rows["o"]]),
                                 torch.stack([n for _, n in rows["b"]]), margin=0.5)
    assert float(total) == pytest.approx(float(ref), rel=1e-4)
    for k in parts:
        assert parts[k] == pytest.approx(ref_parts[k], rel=1e-4, abs=1e-7)


@pytest.mark.unit
def test_shared_loss_leaves_out_the_true_match_and_its_neighbours():
    """Mutation: a non-match at the true match itself (same descriptor) would cost a full margin."""
    d = torch.zeros(3, 10, 10)
    d[0] = torch.arange(10.0)[None, :]  # 1.0 apart per column: far pixels are no hard negatives
    m = torch.tensor([[5, 5]])
    near = torch.tensor([[5, 5], [5, 6]])
    _, parts = contrastive_shared(d, d.clone(), m, m, near, torch.zeros((0, 2), dtype=torch.long), min_px=3.0)
    assert parts["nonmatch_object"] == 0.0 and parts["match"] == 0.0
    _, parts = contrastive_shared(d, d.clone(), m, m, near, torch.zeros((0, 2), dtype=torch.long), min_px=0.0)
    assert parts["nonmatch_object"] == pytest.approx(0.25, abs=1e-3)  # (0.5 - 0)^2, the one hard negative


@pytest.mark.unit
@pytest.mark.slow
def test_stride2_unet_option_is_full_resolution():
    cfg = net_config(TrainConfig(trunk="unet", dim=8, canonical=False))
    assert (cfg.stride, cfg.base, cfg.levels, cfg.dim) == (2, 8, 5, 8)
    net = DescriptorNet(cfg)
    assert 0.45e6 < net.parameters_count() < 0.52e6
    assert net(torch.zeros(1, 3, 30, 50)).shape == (1, 8, 30, 50)  # odd sizes, back at the input resolution
    with pytest.raises(ValueError, match="stride"):
        NetConfig(stride=3)
    # its finest level is at half resolution: a full-resolution pattern still reaches the output (the fine head)
    torch.manual_seed(0)
    small = DescriptorNet(NetConfig(stride=2, base=4, levels=2)).eval()
    x = torch.zeros(1, 3, 16, 16)
    x2 = x.clone()
    x2[..., 7, 7] = 255.0
    with torch.no_grad():
        diff = (small(x2) - small(x)).abs().sum(1)[0]
    assert diff[7, 7] > 0 and diff[7, 7] >= diff.max() * 0.2


@pytest.mark.unit
@pytest.mark.slow
def test_shared_nonmatches_lie_on_the_object_and_on_the_background_of_b(scene_views):
    views, *_ = scene_views
    rng = np.random.default_rng(1)
    pairs = sample_pairs(views[0], views[1], rng, 64, 0)
    assert len(pairs.nonmatch_a) == 0 and len(pairs.match_a)  # matches only: non-matches are drawn in the crop
    h, w = views[1].mask.shape
    for flip in (0.0, 1.0):
        b = make_batch(views[0], views[1], pairs, TrainConfig(crop=0, flip_p=flip, background_p=0.0, nonmatches=200, canonical=False), rng)
        assert b.shared and len(b.nonmatch_a) == 0
        for name, on in (("nonmatch_b_object", True), ("nonmatch_b_background", False)):
            q = getattr(b, name).numpy()
            assert len(q) == 100
            if flip:
                q = np.array([h - 1, w - 1]) - q
            assert (views[1].mask[q[:, 0], q[:, 1]] == on).all()


@pytest.mark.train
def test_a_tiny_run_with_shared_nonmatches_and_two_pairs_per_step_lowers_the_loss(scene_views):
    views, *_ = scene_views
    cfg = TrainConfig(steps=30, seconds=0, base=4, levels=2, stride=2, dim=4, crop=48, matches=32, nonmatches=100, pairs=2,
                      lr=3e-3, seed=0, loss="contrastive")
    batches = PairSampler([views[:2]], cfg)(0)
    assert len(batches) == 2 and all(b.images.shape == (2, 3, 48, 48) for b in batches)
    assert torch.isfinite(loss_fn(cfg.margin)(DescriptorNet(net_config(cfg)), batches))
    model, stats = fit([views[:2]], cfg, progress=False)
    first, last = stats.first_last(10)
    assert stats.steps == 30 and last < 0.8 * first, (first, last)


@pytest.mark.train
def test_a_time_budget_stops_before_the_next_step_would_pass_it():
    """Steps of 0.2 s in a 0.7 s budget: three steps (0.6 s); the former check (stop once past the
    budget) ran a fourth and ended at 0.8 s, over ``--seconds``."""
    import time

    from common import training

    net = torch.nn.Linear(2, 1)

    def batches(_step):
        time.sleep(0.2)
        return torch.ones(4, 2)

    stats = training.train(net, lambda m, x: (m(x) ** 2).mean(), batches, 1000, progress=False, max_seconds=0.7,
                           schedule_by_time=True)
    assert 2 <= stats.steps <= 3 and stats.seconds <= 0.7, (stats.steps, stats.seconds)


@pytest.mark.unit
@pytest.mark.slow
def test_training_fit_scores_a_descriptor_by_its_own_training_views(scene_views):
    """A view against itself (the truth is each pixel itself): a descriptor that knows the pixel
    (colour and image position) scores 1, a constant one only what a fixed pixel of the blob hits."""
    from services.descriptors.evaluate import training_fit

    views, *_ = scene_views

    class Position(torch.nn.Module):
        def forward(self, x):
            h, w = x.shape[-2:]
            rows, cols = torch.meshgrid(torch.arange(h, dtype=x.dtype), torch.arange(w, dtype=x.dtype), indexing="ij")
            return torch.cat([x / 255.0, torch.stack([rows, cols])[None].expand(len(x), -1, -1, -1)], 1)

    class Constant(torch.nn.Module):
        def forward(self, x):
            return torch.zeros_like(x)

    same = [views[0], views[0]]
    got = {name: training_fit(m, same, (1,), np.random.default_rng(0), pairs=1, n=80)[1].summary()
           for name, m in (("position", Position()), ("constant", Constant()))}
    assert got["position"]["n"] == got["constant"]["n"] >= 40
    assert got["position"]["pck5"] == 1.0 and got["position"]["median_px"] == 0.0
    assert got["constant"]["pck10"] < 0.5, got
