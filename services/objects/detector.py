"""Detectors behind one interface: the CPU default (a compact U-Net) and Mask R-CNN for GPU hosts.

:class:`UNet` is a per-object semantic segmenter with an amodal head: for each pixel a softmax
over background + K objects (the **visible** object there) and K sigmoids (object k's **whole**
extent, also where something covers it). A frame gives, per object, the visible pixels of its
class inside the amodal region around the largest visible piece (an occluder in front may
split the visible part: the pieces stay together; distant stray pixels go), a score (mean
probability inside), and the amodal box (the box of that amodal region). One network per scene; its object names come with
the model file.

:class:`MaskRCNNDetector` is the paper's detector (torchvision's Mask R-CNN with a MobileNetV3
backbone) for hosts with the CUDA build of torch and torchvision; torchvision is imported only
when it is built, and a missing torchvision is a clear error.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from services.objects.config import UNetSettings


@dataclass
class Detection2D:
    index: int  # object index in the model's names
    score: float
    mask: np.ndarray  # (H, W) bool, visible part
    box: np.ndarray  # (4,) float x0, y0, x1, y1 (amodal where the detector gives it)


class Detector(ABC):
    names: list[str]

    @abstractmethod
    def detect(self, rgb: np.ndarray) -> list[Detection2D]:
        """Detections of the model's objects in one RGB uint8 frame (at most one per object)."""


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class UNet(nn.Module):
    """Encoder-decoder with skips: ``levels`` poolings, channels ``width * 2**level``.

    Input (N, 3, H, W) float in [0, 1] at any size (resized by ``input_scale`` inside);
    output (N, 1 + 2K, H, W) logits at the input's size: channels 0..K the visible classes
    (0 = background), K+1..2K the amodal masks.
    """

    def __init__(self, s: UNetSettings):
        super().__init__()
        self.settings = s
        w = [s.width * 2 ** i for i in range(s.levels + 1)]
        self.enc = nn.ModuleList([_block(3, w[0])] + [_block(w[i], w[i + 1]) for i in range(s.levels)])
        self.up = nn.ModuleList([nn.Conv2d(w[i + 1], w[i], 1) for i in reversed(range(s.levels))])
        self.dec = nn.ModuleList([_block(2 * w[i], w[i]) for i in reversed(range(s.levels))])
        self.head = nn.Conv2d(w[0], 1 + 2 * s.n_objects, 1)
        self.register_buffer("mean", torch.tensor([0.5, 0.5, 0.5]).view(1, 3, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        H, W = x.shape[-2:]
        s = self.settings.input_scale
        if s != 1.0:
            x = F.interpolate(x, scale_factor=s, mode="bilinear", align_corners=False)
        h = x - self.mean
        skips = []
        for i, enc in enumerate(self.enc):
            if i:
                h = F.max_pool2d(h, 2, ceil_mode=True)
            h = enc(h)
            skips.append(h)
        for up, dec, skip in zip(self.up, self.dec, reversed(skips[:-1])):
            h = F.interpolate(up(h), size=skip.shape[-2:], mode="bilinear", align_corners=False)
            h = dec(torch.cat([h, skip], 1))
        out = self.head(h)
        if out.shape[-2:] != (H, W):
            out = F.interpolate(out, size=(H, W), mode="bilinear", align_corners=False)
        return out


def to_tensor(rgb: np.ndarray | list[np.ndarray], device: str = "cpu") -> torch.Tensor:
    a = np.stack(rgb) if isinstance(rgb, list) else rgb[None]
    if not a.flags.writeable:  # a decoded frame is a read-only view of the payload
        a = a.copy()
    return torch.from_numpy(np.ascontiguousarray(a)).to(device).permute(0, 3, 1, 2).float().div_(255.0)


def unet_loss(model: UNet, batch) -> torch.Tensor:
    """Cross-entropy of the visible classes + binary cross-entropy of the amodal masks."""
    x, sem, amodal = batch
    out = model(x)
    K = model.settings.n_objects
    return F.cross_entropy(out[:, :K + 1], sem) + 0.5 * F.binary_cross_entropy_with_logits(out[:, K + 1:], amodal)


def largest_component(mask: np.ndarray) -> np.ndarray:
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask
    return lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


class UNetDetector(Detector):
    def __init__(self, model: UNet, names: list[str], device: str = "cpu", min_area: int = 30):
        if len(names) != model.settings.n_objects:
            raise ValueError(f"{len(names)} names for a model of {model.settings.n_objects} objects")
        self.model, self.names, self.device, self.min_area = model.to(device).eval(), list(names), device, min_area

    @torch.inference_mode()
    def detect(self, rgb: np.ndarray) -> list[Detection2D]:
        K = len(self.names)
        out = self.model(to_tensor(rgb, self.device))[0]
        prob = out[:K + 1].softmax(0)
        label = prob.argmax(0).cpu().numpy()
        prob = prob.cpu().numpy()
        amodal = (out[K + 1:] > 0).cpu().numpy()
        dets = []
        for k in range(K):
            cls = label == k + 1
            if cls.sum() < self.min_area:
                continue
            core = largest_component(cls)
            if core.sum() < self.min_area:
                continue
            # the amodal part that holds the largest piece; every visible piece inside it is the
            # object's (an occluder in front, a finger, splits the visible mask into pieces)
            n, lab = cv2.connectedComponents((amodal[k] | core).astype(np.uint8), connectivity=8)
            am = np.isin(lab, np.unique(lab[core]))
            m = cls & am
            score = float(prob[k + 1][m].mean())
            ys, xs = np.nonzero(am)
            dets.append(Detection2D(k, score, m, np.array([xs.min(), ys.min(), xs.max(), ys.max()], float)))
        return dets


class MaskRCNNDetector(Detector):
    """torchvision's Mask R-CNN (MobileNetV3-Large FPN backbone), for GPU hosts.

    Needs torchvision (the CUDA build of torch; not a default install). Built untrained here
    (no pretrained weights can be fetched), fine-tuned by ``veg train objects --detector
    maskrcnn``; :func:`baseline_ms` times it on a 320x240 frame.
    """

    def __init__(self, names: list[str], device: str = "cpu", min_score: float = 0.5):
        try:
            from torchvision.models.detection import maskrcnn_mobilenet_v3_large_fpn  # type: ignore[attr-defined]
        except ImportError as e:
            raise RuntimeError(f"the maskrcnn detector needs torchvision, which is not installed ({e}); "
                               "install the CUDA build of torch with torchvision on a GPU host, or use --detector unet") from None
        except AttributeError:
            raise RuntimeError("this torchvision has no Mask R-CNN with a MobileNetV3 backbone; use --detector unet") from None
        self.names, self.device, self.min_score = list(names), device, min_score
        self.model = maskrcnn_mobilenet_v3_large_fpn(weights=None, weights_backbone=None, num_classes=len(names) + 1).to(device).eval()

    @torch.inference_mode()
    def detect(self, rgb: np.ndarray) -> list[Detection2D]:
        out = self.model([to_tensor(rgb, self.device)[0]])[0]
        best: dict[int, Detection2D] = {}
        for box, label, score, mask in zip(out["boxes"], out["labels"], out["scores"], out["masks"]):
            k = int(label) - 1
            if float(score) < self.min_score or k in best:
                continue
            best[k] = Detection2D(k, float(score), (mask[0] > 0.5).cpu().numpy(), box.cpu().numpy().astype(float))
        return list(best.values())


def baseline_ms(repeats: int = 5) -> tuple[float | None, str]:
    """Mask R-CNN MobileNetV3 ms per 320x240 frame on this CPU, or None with the reason."""
    try:
        det = MaskRCNNDetector(["a", "b"])
    except RuntimeError as e:
        return None, str(e)
    rgb = np.zeros((240, 320, 3), np.uint8)
    det.detect(rgb)
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        det.detect(rgb)
        t.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(t)), "measured"
