"""The InfoNCE option of the trainer (``--loss nce``)."""

import math

import pytest
import torch

from services.descriptors.config import TrainConfig
from services.descriptors.loss import info_nce
from services.descriptors.train import fit


def _grid(h: int = 12, w: int = 12) -> torch.Tensor:
    """(2, h, w) descriptors that are each pixel's own (row, col): every pixel told apart."""
    r, c = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    return torch.stack([r, c])


@pytest.mark.unit
def test_a_constant_descriptor_costs_the_log_of_the_candidates_and_a_telling_one_near_nothing():
    m = torch.tensor([[1, 1], [1, 8], [6, 3], [10, 10]])
    neg = torch.tensor([[0, 5], [5, 5], [9, 0]])
    const = torch.zeros(2, 12, 12)
    loss, _ = info_nce(const, const.clone(), m, m, neg, temperature=1.0)
    # A -> B: 4 matches + 3 non-matches; B -> A: 4 matches; all equal logits
    assert float(loss) == pytest.approx(0.5 * (math.log(7) + math.log(4)), rel=1e-5)
    g = _grid() * 3.0  # 9 squared-distance units per pixel step: the true pixel dominates at temperature 1
    good, _ = info_nce(g, g.clone(), m, m, neg, temperature=1.0)
    assert float(good) < 1e-3


@pytest.mark.unit
def test_matches_within_min_px_of_the_true_pixel_are_left_out():
    """Mutation: two matches one pixel apart are the same point; without the exclusion a
    descriptor that gives them the same value costs log 2."""
    d = torch.zeros(1, 4, 4)
    d[0, 0, 3] = 100.0  # the far match is told apart, the two neighbours are not
    m = torch.tensor([[0, 0], [0, 1], [0, 3]])
    kept, _ = info_nce(d, d.clone(), m, m, None, min_px=2.0)
    assert float(kept) == pytest.approx(0.0, abs=1e-6)
    naive, _ = info_nce(d, d.clone(), m, m, None, min_px=0.5)
    assert float(naive) == pytest.approx(2 / 3 * math.log(2), rel=1e-4)


@pytest.mark.unit
def test_bad_loss_settings_fail_before_training():
    with pytest.raises(ValueError, match="loss"):
        TrainConfig(loss="triplet")
    with pytest.raises(ValueError, match="temperature"):
        TrainConfig(loss="nce", temperature=0)


@pytest.mark.train
@pytest.mark.parametrize("kind", ["nce", "both"])
def test_a_tiny_run_with_the_nce_loss_lowers_it(scene_views, kind):
    views, *_ = scene_views
    cfg = TrainConfig(steps=30, seconds=0, loss=kind, base=4, levels=2, crop=48, matches=64, nonmatches=100, lr=3e-3, seed=0)
    _, stats = fit([views[:2]], cfg, progress=False)
    first, last = stats.first_last(10)
    assert stats.steps == 30
    assert first - last > 0.2, (first, last)  # nats: the loss is a log-probability
