"""The descriptors service's logic, free of Zenoh: a camera frame in, its descriptor image out.

``DescriptorsNode.from_file(model)`` loads a model file written by ``veg train descriptors``
(``common.training``: a clear :class:`~common.training.ModelFileError` for a missing, damaged
or foreign file); :meth:`DescriptorsNode.process` runs the network on the frame's colour image
and returns a ``DescriptorImage`` (float16, (H, W, D)) with **the frame's own header** (stamp,
frame_id, seq) and calibration, so that consumers pair it with the frame's depth.

:func:`best_matches` is the matching the graph does (``common.matching.match_points``):
for pixels of one image, the nearest descriptors in another, optionally inside a mask.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from common import training
from common.messages import DescriptorImage, Header, RGBDFrame
from services.descriptors.net import DescriptorNet, describe
from common.matching import match_points


@dataclass
class NodeStats:
    frames: int = 0
    infer_ms: list[float] = field(default_factory=list)

    def as_dict(self) -> dict:
        ms = self.infer_ms[-100:]
        return {"frames": self.frames, "infer_ms_median": round(float(np.median(ms)), 1) if ms else 0.0}


class DescriptorsNode:
    """``crop_margin`` >= 0: the net runs only on the box around what stands on the table (the
    table-plane mask of ``correspondence.object_mask`` from the frame's depth and pose) grown by
    that many pixels; descriptors elsewhere are NaN. A frame where nothing stands on the table
    (or everything does: an uncalibrated pose) is described whole."""

    def __init__(self, model: DescriptorNet, device: str = "cpu", model_id: str = "", crop_margin: int = -1):
        self.model, self.device, self.model_id, self.crop_margin = model.eval(), device, model_id, crop_margin
        self.stats = NodeStats()

    @classmethod
    def from_file(cls, path: str, device: str = "cpu", crop_margin: int = -1) -> "DescriptorsNode":
        loaded = training.load_model(path, expect=DescriptorNet, device=device)
        import hashlib

        return cls(loaded.model, device, hashlib.sha256(loaded.path.read_bytes()).hexdigest()[:12], crop_margin)

    def crop_box(self, frame: RGBDFrame) -> tuple[int, int, int, int] | None:
        """(r0, c0, r1, c1) to describe, or None for the whole frame."""
        if self.crop_margin < 0:
            return None
        from services.descriptors.correspondence import MaskConfig, object_mask  # nearer than 0.2 m: a wrist view's own gripper

        mask = object_mask(frame.depth_m(), frame.calibration.K, frame.calibration.pose, MaskConfig())
        if not mask.any() or mask.mean() > 0.6:
            return None
        rows, cols = np.nonzero(mask.any(1))[0], np.nonzero(mask.any(0))[0]
        h, w = mask.shape
        m = self.crop_margin
        return max(rows[0] - m, 0), max(cols[0] - m, 0), min(rows[-1] + 1 + m, h), min(cols[-1] + 1 + m, w)

    @property
    def dim(self) -> int:
        return self.model.cfg.dim

    def describe(self, rgb: np.ndarray, K: np.ndarray | None = None, T: np.ndarray | None = None) -> np.ndarray:
        """(H, W, 3) uint8 -> (H, W, D) float32 (``K`` and the pose ``T`` for a pose-canonical model)."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"colour image must be (H, W, 3) uint8, got {rgb.dtype}{rgb.shape}")
        return describe(self.model, rgb, self.device, K, T)

    def process(self, frame: RGBDFrame) -> DescriptorImage:
        t = time.perf_counter()
        box = self.crop_box(frame)
        K, T = frame.calibration.K, frame.calibration.pose
        origin = np.zeros(2, np.int64)
        if box is None:
            d = self.describe(frame.color.data, K, T)
        else:  # only the box goes on the wire, at its origin in the frame
            r0, c0, r1, c1 = box
            Kc = np.array(K, float)
            Kc[0, 2] -= c0  # the crop's own camera: its principal point moves with the crop
            Kc[1, 2] -= r0
            d = self.describe(np.ascontiguousarray(frame.color.data[r0:r1, c0:c1]), Kc, T)
            origin = np.array([r0, c0], np.int64)
        self.stats.infer_ms.append((time.perf_counter() - t) * 1e3)
        self.stats.frames += 1
        h = frame.header
        return DescriptorImage(header=Header(h.stamp_ns, h.frame_id, h.seq), data=d.astype(np.float16),
                               calibration=frame.calibration, model=self.model_id, origin=origin)


def best_matches(desc_a: np.ndarray, pixels: np.ndarray, desc_b: np.ndarray, mask_b: np.ndarray | None = None) -> np.ndarray:
    """(N, 2) pixels (row, col) of B whose descriptors are nearest to A's at ``pixels`` (inside ``mask_b``)."""
    mask_b = np.ones(desc_b.shape[:2], bool) if mask_b is None else mask_b
    found, _, _ = match_points(desc_a, pixels, desc_b, mask_b)
    return found
