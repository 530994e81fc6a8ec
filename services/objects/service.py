"""The objects service's stream, free of Zenoh: camera frames in, :class:`ObjectDetections` out
(latest only, replicas, bad frames counted: :class:`common.perception.Perception`)."""

from __future__ import annotations

from common.messages import ObjectDetections, RGBDFrame
from common.perception import Perception
from services.objects.draw import save_overlay
from services.objects.node import ObjectsNode


class ObjectsService(Perception):
    output = ObjectDetections

    def __init__(self, node: ObjectsNode, snapshot: str = "", **kw) -> None:
        super().__init__(node, **kw)
        self.snapshot = snapshot
        self.snapshot_written = ""

    def process(self, frame: RGBDFrame) -> ObjectDetections:
        out = self.node.process(frame)
        if self.snapshot and not self.snapshot_written:  # the first processed frame, drawn
            self.snapshot_written = str(save_overlay(self.snapshot, frame, out))
            self.log.info("wrote %s (%d objects)", self.snapshot_written, len(out.objects))
        return out
