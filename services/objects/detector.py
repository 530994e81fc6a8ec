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

from common.unet import UNetTrunk, fold_batchnorm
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


class UNet(nn.Module):
    """The per-object segmenter: the frame resized by ``input_scale``, a U-Net trunk
    (``common.unet.UNetTrunk``: ``levels`` poolings, channels ``width * 2**level``, BatchNorm,
    1x1 reductions before each upsampling) and a 1x1 head.

    Input (N, 3, H, W) float in [0, 1] at any size; output (N, 1 + 2K, h, w) logits at the
    **network's** resolution (h, w = H, W times ``input_scale``; :meth:`full_size` brings them to
    the frame's): channels 0..K the visible classes (0 = background), K+1..2K the amodal masks.
    The loss is taken at the network's resolution (the targets area-averaged down to it),
    which costs a fraction of a full-size loss.
    """

    def __init__(self, s: UNetSettings):
        super().__init__()
        self.settings = s
        self.trunk = UNetTrunk([s.width * 2 ** i for i in range(s.levels + 1)], 3, norm=True, reduce_up=True, leak=s.leak)
        self.head = nn.Conv2d(self.trunk.out_channels, 1 + 2 * s.n_objects, 1)
        self.register_buffer("mean", torch.tensor([0.5, 0.5, 0.5]).view(1, 3, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = self.settings.input_scale
        if s != 1.0:
            x = F.interpolate(x, scale_factor=s, mode="bilinear", align_corners=False)
        return self.head(self.trunk(x - self.mean))

    @staticmethod
    def full_size(out: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        """Logits ``out`` (N, C, h, w) bilinearly upsampled to the frame's ``size`` (H, W)."""
        return out if tuple(out.shape[-2:]) == tuple(size) else F.interpolate(out, size=size, mode="bilinear", align_corners=False)


def to_tensor(rgb: np.ndarray | list[np.ndarray], device: str = "cpu") -> torch.Tensor:
    a = np.stack(rgb) if isinstance(rgb, list) else rgb[None]
    if not a.flags.writeable:  # a decoded frame is a read-only view of the payload
        a = a.copy()
    return torch.from_numpy(np.ascontiguousarray(a)).to(device).permute(0, 3, 1, 2).float().div_(255.0)


def unet_loss(model: UNet, batch, object_weight: float = 1.0, dice: float = 0.0) -> torch.Tensor:
    """Cross-entropy of the visible classes + binary cross-entropy of the amodal masks, at the
    network's resolution: the full-size targets (``sem`` (N, H, W) class indices, ``amodal``
    (N, K, H, W) float) are area-averaged to it (soft targets at the boundaries, matching the
    bilinear downsampling of the image). ``object_weight`` weighs the object classes against the
    background in the cross-entropy (the objects cover a few % of the pixels: a weight above 1
    makes them learnt in fewer steps); ``dice`` > 0 adds that weight times the object classes'
    soft Dice loss."""
    x, sem, amodal = batch
    out = model(x)
    K = model.settings.n_objects
    size = out.shape[-2:]
    if tuple(size) != tuple(sem.shape[-2:]):
        onehot = F.one_hot(sem, K + 1).permute(0, 3, 1, 2).float()
        sem = F.interpolate(onehot, size=size, mode="area")
        amodal = F.interpolate(amodal, size=size, mode="area")
    else:
        sem = F.one_hot(sem, K + 1).permute(0, 3, 1, 2).float()
    weight = None if object_weight == 1.0 else torch.tensor([1.0] + [float(object_weight)] * K, device=out.device)
    vis = out[:, :K + 1]
    loss = F.cross_entropy(vis, sem, weight=weight) + 0.5 * F.binary_cross_entropy_with_logits(out[:, K + 1:], amodal)
    if dice:
        # soft Dice of each object class over the batch: a small object counts as much as a
        # large one (the cross-entropy alone learns the block long after the ring)
        p = vis.softmax(1)[:, 1:]
        t = sem[:, 1:]
        inter, total = (p * t).sum((0, 2, 3)), (p + t).sum((0, 2, 3))
        present = t.sum((0, 2, 3)) > 0
        if present.any():
            loss = loss + dice * (1 - 2 * inter[present] / total[present].clamp_min(1e-6)).mean()
    return loss


def largest_component(mask: np.ndarray) -> np.ndarray:
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask
    return lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


class UNetDetector(Detector):
    """Detections of a trained :class:`UNet`: runs an inference copy with BatchNorm folded into
    the convolutions (``common.unet.fold_batchnorm``), takes the classes' argmax on the logits
    upsampled to the frame (``max(0).indices``: torch's ``argmax`` over the channel dimension
    is 20x slower here), and per object the pieces of its class that belong to it."""

    def __init__(self, model: UNet, names: list[str], device: str = "cpu", min_area: int = 30, reach: float = 0.5):
        if len(names) != model.settings.n_objects:
            raise ValueError(f"{len(names)} names for a model of {model.settings.n_objects} objects")
        self.model, self.names, self.device, self.min_area = model.to(device).eval(), list(names), device, min_area
        self.reach = reach  # pieces within reach * sqrt(the object's area) of it are the object's
        self.net = fold_batchnorm(self.model)

    @torch.inference_mode()
    def detect(self, rgb: np.ndarray) -> list[Detection2D]:
        K = len(self.names)
        H, W = rgb.shape[:2]
        lo = self.net(to_tensor(rgb, self.device))  # (1, 1 + 2K, h, w) at the network's resolution
        h, w = lo.shape[-2:]
        full = UNet.full_size(lo, (H, W))[0]
        prob = full[:K + 1].softmax(0)
        label = prob.max(0).indices.cpu().numpy()
        prob = prob.cpu().numpy()
        amodal = (full[K + 1:] > 0).cpu().numpy()
        lo = lo[0]
        label_lo = lo[:K + 1].max(0).indices.cpu().numpy()
        amodal_lo = (lo[K + 1:] > 0).cpu().numpy()
        px = (H * W) / (h * w)  # full-resolution pixels per network pixel
        grow = np.ones((3, 3), np.uint8)
        dets = []
        for k in range(K):
            # which pieces are the object's is decided at the network's resolution (a quarter of
            # the pixels); the mask itself is the full-resolution class inside that region
            cls = label_lo == k + 1
            if cls.sum() * px < self.min_area:
                continue
            core = largest_component(cls)
            if core.sum() * px < self.min_area:
                continue
            # the amodal part that holds the largest piece, and every piece of the class that
            # reaches within a finger's width of it: an occluder in front (a finger, the thumb of
            # a pinch) splits the visible mask into pieces, and the amodal head may not span them
            n, lab = cv2.connectedComponents((amodal_lo[k] | core).astype(np.uint8), connectivity=8)
            am = np.isin(lab, np.unique(lab[core]))
            r = int(round(self.reach * np.sqrt(am.sum())))
            near = cv2.dilate(am.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))).astype(bool) if r else am
            n, lab = cv2.connectedComponents(cls.astype(np.uint8), connectivity=8)
            region = am | np.isin(lab, np.setdiff1d(np.unique(lab[near & cls]), [0]))
            if (h, w) != (H, W):  # one network pixel of margin: the full-size class edge lies within it
                region = cv2.resize(cv2.dilate(region.astype(np.uint8), grow), (W, H), interpolation=cv2.INTER_NEAREST).astype(bool)
            m = (label == k + 1) & region
            if m.sum() < self.min_area:
                continue
            score = float(prob[k + 1][m].mean())
            ys, xs = np.nonzero((amodal[k] & region) | m)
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
        except (RuntimeError, OSError) as e:  # a torchvision built for another torch: its operators do not load
            raise RuntimeError(f"torchvision is installed but its operators do not load with this torch {torch.__version__} ({str(e).strip().splitlines()[-1][:160]}): "
                               "the registry's torchvision wheels link the CUDA build of torch (libc10_cuda.so); "
                               "install the CUDA build of torch with torchvision on a GPU host, or use --detector unet") from None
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
