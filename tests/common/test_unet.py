"""common/unet.py: the U-Net trunk's shapes and BatchNorm folding."""

import pytest
import torch
from torch import nn

from common.unet import UNetTrunk, fold_batchnorm


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("reduce_up,norm", [(True, True), (False, False)])
def test_the_trunk_keeps_the_input_size_at_odd_sizes(reduce_up, norm):
    t = UNetTrunk([4, 8, 16], in_channels=3, norm=norm, reduce_up=reduce_up).eval()
    with torch.no_grad():
        y = t(torch.rand(2, 3, 37, 51))
    assert y.shape == (2, 4, 37, 51) and t.out_channels == 4


@pytest.mark.unit
@pytest.mark.slow
def test_folding_batchnorm_keeps_the_outputs_and_leaves_no_batchnorm():
    torch.manual_seed(0)
    t = UNetTrunk([4, 8], norm=True)
    t.train()
    with torch.no_grad():  # move the running statistics away from 0/1, so folding has something to fold
        for _ in range(3):
            t(torch.rand(4, 3, 16, 16) * 3 + 1)
    t.eval()
    f = fold_batchnorm(t)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in f.modules())
    assert any(isinstance(m, nn.BatchNorm2d) for m in t.modules())  # the original is untouched
    x = torch.rand(2, 3, 20, 24)
    with torch.no_grad():
        assert torch.allclose(t(x), f(x), atol=1e-5)
    # a mutation: dropping the BatchNorms without folding them changes the outputs
    broken = fold_batchnorm(t)
    plain = UNetTrunk([4, 8], norm=True).eval()
    plain.load_state_dict(t.state_dict())
    for seq in plain.modules():
        if isinstance(seq, nn.Sequential):
            for i, m in enumerate(seq):
                if isinstance(m, nn.BatchNorm2d):
                    seq[i] = nn.Identity()
    with torch.no_grad():
        assert not torch.allclose(plain(x), broken(x), atol=1e-3)


@pytest.mark.unit
def test_too_few_levels_is_an_error():
    with pytest.raises(ValueError, match="at least two levels"):
        UNetTrunk([8])
