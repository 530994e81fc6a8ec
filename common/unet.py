"""A U-Net trunk (encoder-decoder with skips) for the services' dense networks, and BN folding.

:class:`UNetTrunk` takes ``(N, in_channels, H, W)`` at any size and gives features
``(N, widths[0], H, W)``: one resolution per entry of ``widths`` (so ``len(widths) - 1``
max-poolings, ``ceil_mode`` so odd sizes work), each a block of two 3x3 convolutions
(+ BatchNorm with ``norm``) + ReLU (or LeakyReLU, ``leak``); on the way up, bilinear upsampling to the skip's size and a
block over the concatenation. ``reduce_up`` puts a 1x1 convolution to the skip's width before
the upsampling (cheaper: the upsampled map has fewer channels; the objects detector uses it);
without it the block sees the deeper level's channels as they are (the descriptors' shape).

:func:`fold_batchnorm` returns an inference copy with every Conv2d + BatchNorm2d pair folded
into one convolution (``torch.nn.utils.fusion.fuse_conv_bn_eval``): the same outputs, and on
these CPUs a 30-45 % shorter forward pass (BatchNorm is a memory-bound pass of its own).

Importing this module loads nothing heavy (every ``common`` module imports light,
``tests/common/test_imports.py``): torch is imported, and the classes and functions below are
made, at the first use of one of them (module ``__getattr__``).
"""

from __future__ import annotations

from collections.abc import Sequence

from common.lazy import lazy_getattr

__all__ = ["conv_block", "UNetTrunk", "fold_batchnorm"]  # noqa: F822 - made by _build() at first use (module __getattr__)


__getattr__ = lazy_getattr(globals(), __all__, lambda: _build())


def _build() -> None:
    import copy

    import torch
    from torch import nn
    from torch.nn import functional as F
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    def conv_block(cin: int, cout: int, norm: bool = True, leak: float = 0.0) -> nn.Sequential:
        """Two 3x3 convolutions, each followed by BatchNorm (``norm``) and ReLU (LeakyReLU with
        slope ``leak`` > 0: a unit that is off for some input still passes a gradient there)."""
        layers: list[nn.Module] = []
        for a, b in ((cin, cout), (cout, cout)):
            layers.append(nn.Conv2d(a, b, 3, padding=1, bias=not norm))
            if norm:
                layers.append(nn.BatchNorm2d(b))
            layers.append(nn.LeakyReLU(leak, inplace=True) if leak else nn.ReLU(inplace=True))
        return nn.Sequential(*layers)


    class UNetTrunk(nn.Module):
        def __init__(self, widths: Sequence[int], in_channels: int = 3, norm: bool = True, reduce_up: bool = True, leak: float = 0.0):
            super().__init__()
            w = [int(c) for c in widths]
            if len(w) < 2 or min(w) < 1 or in_channels < 1:
                raise ValueError(f"UNetTrunk widths {tuple(widths)}: at least two levels of at least one channel")
            self.widths = tuple(w)
            self.enc = nn.ModuleList([conv_block(in_channels, w[0], norm, leak)] + [conv_block(w[i], w[i + 1], norm, leak) for i in range(len(w) - 1)])
            levels = list(reversed(range(len(w) - 1)))
            self.up = nn.ModuleList([nn.Conv2d(w[i + 1], w[i], 1) if reduce_up else nn.Identity() for i in levels])
            self.dec = nn.ModuleList([conv_block((2 * w[i]) if reduce_up else (w[i + 1] + w[i]), w[i], norm, leak) for i in levels])

        @property
        def out_channels(self) -> int:
            return self.widths[0]

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            skips = []
            for i, enc in enumerate(self.enc):
                if i:
                    x = F.max_pool2d(x, 2, ceil_mode=True)
                x = enc(x)
                skips.append(x)
            for up, dec, skip in zip(self.up, self.dec, reversed(skips[:-1])):
                x = F.interpolate(up(x), size=skip.shape[-2:], mode="bilinear", align_corners=False)
                x = dec(torch.cat([x, skip], 1))
            return x


    def fold_batchnorm(model: nn.Module) -> nn.Module:
        """An eval-mode copy of ``model`` with each Conv2d directly followed by a BatchNorm2d (inside an
        ``nn.Sequential``) replaced by one folded Conv2d and the BatchNorm by an Identity."""
        m = copy.deepcopy(model).eval()
        for seq in m.modules():
            if not isinstance(seq, nn.Sequential):
                continue
            for i in range(len(seq) - 1):
                if isinstance(seq[i], nn.Conv2d) and isinstance(seq[i + 1], nn.BatchNorm2d):
                    seq[i] = fuse_conv_bn_eval(seq[i], seq[i + 1])
                    seq[i + 1] = nn.Identity()
        return m

    for obj in (conv_block, UNetTrunk, fold_batchnorm):
        obj.__module__, obj.__qualname__ = __name__, obj.__name__
    globals().update(conv_block=conv_block, UNetTrunk=UNetTrunk, fold_batchnorm=fold_batchnorm)
