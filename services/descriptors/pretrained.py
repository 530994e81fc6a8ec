"""Descriptor networks on pretrained trunks whose weights come inside installed packages (NOTICE):

* ``lite0``: EfficientNet-Lite0 with ImageNet weights (``common.lite0``); taps: block 2
  (24 channels, stride 4) and block 4 (40 channels, stride 8).
* ``xfeat``: XFeat's local-feature network, trained for image matching on MegaDepth
  (``services.descriptors.xfeat``); taps: block 2 (24 channels, stride 4) and its fused 64-channel
  matching features (stride 8). XFeat reads a grey image.

Both: the stride-8 tap upsampled onto the stride-4 one, each L2-normalised and concatenated; a 1x1
head to D (a random orthogonal projection, so the frozen features' matches hold from the first step,
plus a small MLP starting at zero), the output L2-normalised; bilinear to the input size.
``head=False``: the normalised taps themselves (the frozen-feature probe). Fine-tuning trains the
trunk at ``trunk_lr`` of the head's learning rate, its batch norm kept at the package's statistics.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from typing import Any

from common import lite0
from services.descriptors import xfeat

PRETRAINED = {"lite0": 64, "xfeat": 88}  # trunks read from a package's weights file: the channels of their taps
MEAN = (0.485, 0.456, 0.406)  # ImageNet's, which the descriptor network normalises its input with
STD = (0.229, 0.224, 0.225)

LITE0_TAPS = (2, 4)


def check_weights(trunk: str) -> str:
    """The pretrained trunk's weights file, found in its installed package and of the expected sha256
    (ValueError naming the package or the file otherwise): checked before any work starts."""
    from common.digest import file_sha256

    module = lite0 if trunk == "lite0" else xfeat
    path = module.weights_path()
    if file_sha256(path) != module.WEIGHTS_SHA256:
        raise ValueError(f"trunk {trunk}: {path} is not the weights file veg was built on (sha256 {module.WEIGHTS_SHA256[:12]}...)")
    return str(path)  # blocks whose outputs feed the head: 24 channels at stride 4, 40 at stride 8


class PretrainedFCN(nn.Module):
    """(B, 3, H, W) ImageNet-normalised RGB -> (B, D, H, W) descriptors (``coarse``: at stride 4)."""

    def __init__(self, cfg: Any, pretrained: bool = True) -> None:
        """``cfg``: the network's ``NetConfig`` (``trunk``, ``dim``, ``frozen``, ``head``)."""
        super().__init__()
        self.kind = cfg.trunk
        if cfg.trunk == "lite0":
            self.trunk = lite0.Lite0(last=max(LITE0_TAPS))
        else:
            self.trunk = xfeat.XFeatNet()
            self.register_buffer("rgb_mean", torch.tensor(MEAN).view(1, 3, 1, 1), persistent=False)
            self.register_buffer("rgb_std", torch.tensor(STD).view(1, 3, 1, 1), persistent=False)
        self.weights = (lite0 if cfg.trunk == "lite0" else xfeat).load_weights(self.trunk) if pretrained else {}
        channels = PRETRAINED[cfg.trunk]
        self.frozen = cfg.frozen or not cfg.head
        if self.frozen:
            self.trunk.requires_grad_(False)
        self.head = self.skip = None
        if cfg.head:
            self.skip = nn.Conv2d(channels, cfg.dim, 1, bias=False)
            with torch.no_grad():
                q = torch.linalg.qr(torch.randn(channels, channels))[0][:cfg.dim] if cfg.dim <= channels else \
                    torch.randn(cfg.dim, channels) / channels ** 0.5
                self.skip.weight.copy_(q.view(cfg.dim, channels, 1, 1))
            self.head = nn.Sequential(nn.Conv2d(channels, 64, 1), nn.ReLU(inplace=True), nn.Conv2d(64, cfg.dim, 1))
            nn.init.zeros_(self.head[2].weight)
            nn.init.zeros_(self.head[2].bias)

    def train(self, mode: bool = True) -> "PretrainedFCN":
        super().train(mode)
        self.trunk.eval()  # batch norm keeps the package's statistics: a few crops per step are no batch to estimate them on
        return self

    def taps(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The trunk's (stride-4, stride-8) taps of ImageNet-normalised RGB."""
        if self.kind == "lite0":
            a, b = self.trunk(x, LITE0_TAPS)
            return a, b
        h, w = x.shape[-2:]
        grey = xfeat.XFeatNet.grey(x * self.rgb_std + self.rgb_mean)  # back to RGB in [0, 1], then XFeat's grey
        a, b = self.trunk.taps(xfeat.pad_to_multiple(grey))
        return a[..., : -(-h // 4), : -(-w // 4)], b[..., : -(-h // 8), : -(-w // 8)]

    def coarse(self, x: torch.Tensor) -> torch.Tensor:
        """(B, D, ceil(H/4), ceil(W/4)) descriptors at stride 4."""
        a, b = self.taps(x)
        b = F.interpolate(b, size=a.shape[-2:], mode="bilinear", align_corners=False)
        f = torch.cat([F.normalize(a, dim=1), F.normalize(b, dim=1)], 1)
        if self.head is None:
            return f
        return F.normalize(self.skip(f) + self.head(f), dim=1)

    def param_groups(self, lr: float, trunk_lr: float) -> list[dict]:
        """The optimiser's groups: the pretrained trunk at ``trunk_lr`` times ``lr`` (if it trains), the head at ``lr``."""
        head = [p for n, p in self.named_parameters() if not n.startswith("trunk.") and p.requires_grad]
        trunk = [p for p in self.trunk.parameters() if p.requires_grad]
        return [{"params": head, "lr": lr}] + ([{"params": trunk, "lr": lr * trunk_lr}] if trunk else [])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.interpolate(self.coarse(x), size=x.shape[-2:], mode="bilinear", align_corners=False)
