"""The objects service's logic, free of Zenoh: camera frame in, object detections out.

Per frame and object of the model: score, amodal box, visible mask, and the 3D centroid in
the table frame (``geometry.centroid``: median valid depth inside the mask, deprojected with
the frame's K and camera pose, plus the object's surface-to-centre depth offset from training).
An object the detector misses (or whose mask has no valid depth) is published at its last
known location with ``stale`` True (no mask), as the paper does; one never seen is absent.

Replicas (several processes sharing one camera stream, each frame processed once) are the
perception pipeline's (``common/perception.py``), not the node's.

``common.graph.nodes.object_nodes`` turns a detections message into the graph's ``ObjectNode`` s.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.messages import ObjectDetection, ObjectDetections, RGBDFrame
from common.training import ModelFileError, load_model
from services.objects.config import DetectConfig
from services.objects.detector import Detector, UNet, UNetDetector
from services.objects.geometry import centroid


@dataclass
class NodeStats:
    frames: int = 0  # frames processed
    detections: int = 0
    stale: int = 0
    infer_ms: list[float] = field(default_factory=list)

    def as_dict(self) -> dict:
        ms = self.infer_ms[-200:]
        return {"frames": self.frames, "detections": self.detections, "stale": self.stale,
                "infer_ms_median": round(float(np.median(ms)), 1) if ms else None}


def load_detector(path: str | Path, device: str = "cpu", min_area: int = 30) -> tuple[UNetDetector, dict]:
    """The detector of a model file written by ``veg train objects``, and the file's metadata."""
    lm = load_model(path, UNet, device)
    names = lm.meta.get("names")
    if not isinstance(names, list) or len(names) != lm.settings.n_objects:
        raise ModelFileError(f"{path}: its object names {names!r} do not fit a model of {lm.settings.n_objects} objects")
    return UNetDetector(lm.model, names, device, min_area), lm.meta


class ObjectsNode:
    def __init__(self, detector: Detector, meta: dict | None = None, *, model: str = "", camera: str = "front",
                 cfg: DetectConfig = DetectConfig()):
        self.detector, self.meta, self.model, self.camera = detector, dict(meta or {}), model, camera
        self.cfg = cfg
        self.offsets: dict[str, float] = dict(self.meta.get("depth_offset_m") or {})
        self.last: dict[str, ObjectDetection] = {}
        self.stats = NodeStats()

    @classmethod
    def from_file(cls, path: str | Path, device: str = "cpu", **kw) -> "ObjectsNode":
        det, meta = load_detector(path, device)
        return cls(det, meta, model=Path(path).name, **kw)

    def warm_up(self) -> float:
        """One detection on a blank frame of the training size (the first call of a fresh process is
        slow: torch's lazy set-up took seconds under load, past the graph's per-step timeout); the
        node's state and stats are untouched. Returns its seconds."""
        w, h = (self.meta.get("image_size") or [320, 240])[:2]
        t0 = time.perf_counter()
        self.detector.detect(np.zeros((int(h), int(w), 3), np.uint8))
        return time.perf_counter() - t0

    @property
    def names(self) -> list[str]:
        return list(self.detector.names)

    def process(self, frame: RGBDFrame) -> ObjectDetections:
        """Detections of ``frame`` with its header (stamp, seq, frame_id)."""
        t0 = time.perf_counter()
        dets = self.detector.detect(frame.color.data)
        ms = (time.perf_counter() - t0) * 1e3
        depth = frame.depth_m()
        K, pose = frame.calibration.K, frame.calibration.pose
        seen: dict[str, ObjectDetection] = {}
        for d in dets:
            name = self.detector.names[d.index]
            if d.score < self.cfg.min_score or d.mask.sum() < self.cfg.min_area:
                continue
            c = centroid(d.mask, depth, K, pose, self.offsets.get(name, 0.0))
            if c is None:  # no valid depth under the mask: located nowhere new
                continue
            seen[name] = ObjectDetection(name, d.score, c, d.box, False, d.mask.astype(np.uint8))
        objects = []
        for name in self.names:
            if name in seen:
                objects.append(seen[name])
                self.last[name] = seen[name]
            elif name in self.last:
                prev = self.last[name]
                objects.append(ObjectDetection(name, prev.score, prev.centroid, prev.box, True, None))
                self.stats.stale += 1
        self.stats.frames += 1
        self.stats.detections += len(seen)
        self.stats.infer_ms.append(ms)
        del self.stats.infer_ms[:-1000]
        return ObjectDetections(header=frame.header, camera=self.camera, model=self.model, objects=objects, infer_ms=ms)
