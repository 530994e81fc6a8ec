"""Fully convolutional dense descriptor networks: an RGB image in, (D, H, W) descriptors out.

Trunks (``NetConfig.trunk``); ``lite0`` and ``xfeat`` carry weights read from installed packages
(``services.descriptors.pretrained``), the others are trained from scratch:

* ``unet`` (the CPU default, chosen by measurement, see the README): ``levels`` resolutions of
  two 3x3 conv + ReLU, ``base`` channels doubling per level, bilinear upsampling with skip
  connections, a 1x1 head to D channels at the input resolution. 4 levels x 16 channels:
  0.49 M parameters. ``stride`` 2 or 4 runs the U-Net at 1/stride of the input resolution
  (a strided 3x3 conv stem) and brings it back to the input resolution with a **fine head**:
  the trunk's features upsampled bilinearly, concatenated with a cheap full-resolution 3x3
  conv of the image (``base // 2`` channels), two 1x1 convs to D. Most of a U-Net's work is
  at its finest level, so stride 2 costs about a quarter (and doubles the receptive field).
* ``resnet34``: the paper's trunk shape, a ResNet-34 (basic blocks 3-4-6-3, 64-512 channels,
  stride 32) written here, since torchvision is not installed, so **randomly initialised**, not
  ImageNet-pretrained; its features are upsampled and fused FCN-style (stride 32 -> 16 -> 8 ->
  full resolution). ``resnet_layers`` and ``resnet_width`` make lighter variants.

The input is normalised inside the network (``x/255`` minus ImageNet's mean over its std), so
callers pass uint8-range RGB as float.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from common.unet import UNetTrunk
from services.descriptors.pretrained import MEAN, PRETRAINED, STD, PretrainedFCN

TRUNKS = ("unet", "resnet34", "lite0", "xfeat")


@dataclass(frozen=True)
class NetConfig:
    dim: int = 3  # descriptor dimension D (Dense Object Nets: 3, the paper's appendix: 4)
    trunk: str = "unet"
    base: int = 16  # unet: channels of the first level
    levels: int = 4  # unet: resolutions (3 poolings for 4)
    resnet_layers: tuple[int, ...] = (3, 4, 6, 3)
    resnet_width: int = 64
    norm: bool = False  # unet: batch norm after each 3x3 conv (folded into the conv at inference)
    stride: int = 1  # unet: resolution of its finest level, 1/stride of the input (1, 2 or 4)
    frozen: bool = False  # lite0, xfeat: the pretrained trunk is not trained (only the head is)
    head: bool = True  # lite0, xfeat: a trained 1x1 head to D; False: the trunk's taps, each L2-normalised, concatenated (D = 64, 88)
    canonical: bool = False  # describe each frame turned so the table's +x axis points right (common.canonical)

    def __post_init__(self) -> None:
        if not 1 <= self.dim <= 128:
            raise ValueError(f"dim {self.dim}: descriptor dimension must be in [1, 128]")
        if self.trunk not in TRUNKS:
            raise ValueError(f"trunk {self.trunk!r}: expected one of {', '.join(TRUNKS)}")
        if not 2 <= self.levels <= 6:
            raise ValueError(f"levels {self.levels}: must be in [2, 6]")
        if not 4 <= self.base <= 128:
            raise ValueError(f"base {self.base}: must be in [4, 128]")
        if len(self.resnet_layers) != 4 or any(int(n) < 1 for n in self.resnet_layers):
            raise ValueError(f"resnet_layers {self.resnet_layers}: four stage depths of at least 1")
        if self.stride not in (1, 2, 4):
            raise ValueError(f"stride {self.stride}: must be 1, 2 or 4")
        if not 8 <= self.resnet_width <= 128:
            raise ValueError(f"resnet_width {self.resnet_width}: must be in [8, 128]")
        object.__setattr__(self, "resnet_layers", tuple(int(n) for n in self.resnet_layers))
        if self.trunk in PRETRAINED and not self.head and self.dim != PRETRAINED[self.trunk]:
            raise ValueError(f"dim {self.dim}: {self.trunk} without a head gives its {PRETRAINED[self.trunk]} trunk channels")


class UNet(nn.Module):
    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        ch = [cfg.base * 2 ** k for k in range(cfg.levels)]
        self.stride = cfg.stride
        if cfg.stride > 1:  # strided stem, the U-Net at 1/stride, a full-resolution fine head
            fine = max(cfg.base // 2, 4)
            self.stem = nn.Sequential(nn.Conv2d(3, ch[0], 3, cfg.stride, 1), nn.ReLU(inplace=True))
            self.fine = nn.Sequential(nn.Conv2d(3, fine, 3, padding=1), nn.ReLU(inplace=True))
            self.fuse = nn.Sequential(nn.Conv2d(ch[0] + fine, ch[0], 1), nn.ReLU(inplace=True))
        # common.unet's trunk without the 1x1 reductions: each decoder block sees the deeper level's channels as they are
        self.trunk = UNetTrunk(ch, in_channels=ch[0] if cfg.stride > 1 else 3, norm=cfg.norm, reduce_up=False)
        self.head = nn.Conv2d(ch[0], cfg.dim, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        image = x
        if self.stride > 1:
            x = self.stem(x)
        x = self.trunk(x)
        if self.stride > 1:
            x = F.interpolate(x, size=image.shape[-2:], mode="bilinear", align_corners=False)
            x = self.fuse(torch.cat([x, self.fine(image)], 1))
        return self.head(x)


class _Basic(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int) -> None:
        super().__init__()
        self.c1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.b1 = nn.BatchNorm2d(cout)
        self.c2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.b2 = nn.BatchNorm2d(cout)
        self.short = None if stride == 1 and cin == cout else nn.Sequential(
            nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.b2(self.c2(F.relu(self.b1(self.c1(x)))))
        return F.relu(y + (x if self.short is None else self.short(x)))


class ResNetFCN(nn.Module):
    """ResNet basic-block trunk (stride 32) with FCN-8s-style fusion, upsampled to the input."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        w = cfg.resnet_width
        self.stem = nn.Sequential(nn.Conv2d(3, w, 7, 2, 3, bias=False), nn.BatchNorm2d(w), nn.ReLU(inplace=True),
                                  nn.MaxPool2d(3, 2, 1))
        stages, cin = [], w
        for k, n in enumerate(cfg.resnet_layers):
            cout = w * 2 ** k
            stages.append(nn.Sequential(*[_Basic(cin if i == 0 else cout, cout, (1 if k == 0 else 2) if i == 0 else 1)
                                          for i in range(n)]))
            cin = cout
        self.stages = nn.ModuleList(stages)
        self.score = nn.ModuleList([nn.Conv2d(w * 2 ** k, cfg.dim, 1) for k in (1, 2, 3)])  # strides 8, 16, 32

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        x = self.stem(x)
        feats = []
        for s in self.stages:
            x = s(x)
            feats.append(x)
        y = self.score[2](feats[3])
        for k in (1, 0):
            f = self.score[k](feats[k + 1])
            y = F.interpolate(y, size=f.shape[-2:], mode="bilinear", align_corners=False) + f
        return F.interpolate(y, size=size, mode="bilinear", align_corners=False)


class DescriptorNet(nn.Module):
    """(B, 3, H, W) RGB in [0, 255] -> (B, D, H, W) descriptors."""

    def __init__(self, cfg: NetConfig, pretrained: bool = True) -> None:
        super().__init__()
        self.cfg = cfg
        if cfg.trunk in PRETRAINED:  # ``pretrained=False`` when a model file's own weights replace the package's
            self.trunk = PretrainedFCN(cfg, pretrained)
        else:
            self.trunk = UNet(cfg) if cfg.trunk == "unet" else ResNetFCN(cfg)
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1) * 255.0, persistent=False)
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1) * 255.0, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.trunk((x - self.mean) / self.std)

    @classmethod
    def for_loading(cls, cfg: NetConfig) -> "DescriptorNet":
        """The network a model file's weights are loaded into: no ImageNet weights read first."""
        return cls(cfg, pretrained=False)

    def coarse(self, x: torch.Tensor) -> tuple[torch.Tensor, int]:
        """(descriptors at the trunk's output resolution, its stride): lite0 and xfeat at stride 4, the others at 1."""
        x = (x - self.mean) / self.std
        if self.cfg.trunk in PRETRAINED:
            return self.trunk.coarse(x), 4
        return self.trunk(x), 1

    def parameters_count(self) -> int:
        return sum(p.numel() for p in self.parameters())


def image_tensor(rgb, device: str = "cpu") -> torch.Tensor:
    """(H, W, 3) uint8 numpy -> (1, 3, H, W) float tensor."""
    t = torch.from_numpy(rgb).to(device)
    return t.permute(2, 0, 1).unsqueeze(0).float()


def sample_at(coarse: torch.Tensor, uv: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """(N, D) descriptors of a (1, D, h, w) map at (N, 2) float pixels (u, v) of the (H, W) image
    it was computed on: bilinear, as upsampling the map to (H, W) and reading it there would give."""
    H, W = size
    grid = torch.stack([2 * (uv[:, 0] + 0.5) / W - 1, 2 * (uv[:, 1] + 0.5) / H - 1], -1).view(1, 1, -1, 2)
    out = F.grid_sample(coarse, grid.to(coarse.dtype), mode="bilinear", padding_mode="border", align_corners=False)
    return out[0, :, 0].T


def _turn(model: DescriptorNet, rgb, K, T):
    if not model.cfg.canonical:
        return None
    if K is None or T is None:
        raise ValueError("this descriptor model describes pose-canonical views: the frame's K and pose are needed")
    from common.canonical import turn_for

    return turn_for(K, T, rgb.shape[:2])


@torch.inference_mode()
def describe_at(model: DescriptorNet, rgb, pixels, device: str = "cpu", K=None, T=None):
    """(N, D) float32 descriptors at (N, 2) (row, col) pixels of an (H, W, 3) uint8 frame: the net
    runs once at its own resolution and only the asked pixels are read from its map (turned to the
    pose-canonical view first when the model was trained on one: ``K`` and the pose ``T`` needed)."""
    model.eval()
    turn = _turn(model, rgb, K, T)
    img = rgb if turn is None else turn.image(rgb)
    coarse, _ = model.coarse(image_tensor(img, device))
    uv = np.asarray(pixels, float).reshape(-1, 2)[:, ::-1]
    if turn is not None:
        uv = turn.pixels(uv)
    d = sample_at(coarse, torch.from_numpy(np.ascontiguousarray(uv)).float().to(coarse.device), img.shape[:2])
    return d.float().cpu().numpy()


@torch.inference_mode()
def describe(model: DescriptorNet, rgb, device: str = "cpu", K=None, T=None):
    """(H, W, 3) uint8 -> (H, W, D) float32 numpy descriptors (``describe_at`` every pixel)."""
    model.eval()
    cfg = getattr(model, "cfg", None)  # any module mapping images to descriptor maps is described whole
    if cfg is None or (not cfg.canonical and cfg.trunk not in PRETRAINED):
        d = model(image_tensor(rgb, device))[0]
        return d.permute(1, 2, 0).float().cpu().numpy()
    h, w = rgb.shape[:2]
    rows, cols = np.mgrid[0:h, 0:w]
    d = describe_at(model, rgb, np.stack([rows.ravel(), cols.ravel()], 1), device, K, T)
    return d.reshape(h, w, -1)
