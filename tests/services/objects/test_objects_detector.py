import numpy as np
import pytest
import torch

from services.objects.config import UNetSettings
from services.objects.detector import UNet, UNetDetector

pytestmark = pytest.mark.unit


class _Logits(UNet):
    """A U-Net whose output is fixed logits (to test what the detector makes of them)."""

    def __init__(self, out: torch.Tensor):
        super().__init__(UNetSettings(n_objects=1, width=4, levels=1))
        self.out = out

    def forward(self, x):
        return self.out[None]


def test_an_object_split_by_an_occluder_keeps_both_pieces_and_drops_strays():
    H, W = 40, 60
    out = torch.full((3, H, W), -5.0)  # background / object 0 / object 0 amodal
    out[0] = 5.0
    out[1, 10:30, 10:20] = 10.0  # left piece
    out[1, 10:30, 24:30] = 10.0  # right piece, a finger (background) between them
    out[1, 2:5, 50:55] = 10.0  # a stray blob far away
    out[2, 10:30, 10:30] = 5.0  # the amodal head: one object under the finger
    det = UNetDetector(_Logits(out), ["block"], min_area=10)
    (d,) = det.detect(np.zeros((H, W, 3), np.uint8))
    assert d.mask[10:30, 10:20].all() and d.mask[10:30, 24:30].all()
    assert not d.mask[2:5, 50:55].any() and not d.mask[:, 20:24].any()
    assert d.box.tolist() == [10, 10, 29, 29]  # amodal: spans the occluded part too
    assert d.score > 0.99
    # without the amodal head's help the piece beyond the finger (4 px away, within reach:
    # 0.5 * sqrt(200 px) = 7 px) is still the object's; the stray blob (21 px away) is not
    out[2] = -5.0
    (d,) = UNetDetector(_Logits(out), ["block"], min_area=10).detect(np.zeros((H, W, 3), np.uint8))
    assert d.mask.sum() == 320 and d.box.tolist() == [10, 10, 29, 29] and not d.mask[2:5, 50:55].any()
    # the same with no reach (the previous rule): only the largest piece, the pinch's miss
    (d,) = UNetDetector(_Logits(out), ["block"], min_area=10, reach=0.0).detect(np.zeros((H, W, 3), np.uint8))
    assert d.mask.sum() == 200 and d.box.tolist() == [10, 10, 19, 29]


def test_unet_output_has_the_network_size_its_channels_and_full_size_brings_it_to_the_input():
    m = UNet(UNetSettings(n_objects=3, width=4, levels=3, input_scale=0.5)).eval()
    with torch.no_grad():
        y = m(torch.rand(2, 3, 61, 83))
    assert y.shape == (2, 7, 30, 41)
    assert UNet.full_size(y, (61, 83)).shape == (2, 7, 61, 83)


def test_mask_rcnn_without_a_working_torchvision_is_a_clear_error(monkeypatch):
    import sys
    import types

    import pytest

    from services.objects.detector import MaskRCNNDetector, baseline_ms

    # torchvision absent
    monkeypatch.setitem(sys.modules, "torchvision", None)
    monkeypatch.setitem(sys.modules, "torchvision.models", None)
    monkeypatch.setitem(sys.modules, "torchvision.models.detection", None)
    with pytest.raises(RuntimeError, match="needs torchvision, which is not installed"):
        MaskRCNNDetector(["a"])
    # torchvision present but built for the CUDA torch: importing its detection models fails on its operators
    broken = types.ModuleType("torchvision.models.detection")

    def _fail(name):
        raise RuntimeError("operator torchvision::nms does not exist")

    broken.__getattr__ = _fail
    monkeypatch.setitem(sys.modules, "torchvision.models.detection", broken)
    with pytest.raises(RuntimeError, match="operators do not load with this torch .*nms does not exist.*libc10_cuda"):
        MaskRCNNDetector(["a"])
    ms, why = baseline_ms(1)
    assert ms is None and "operators do not load" in why
