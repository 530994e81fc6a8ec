"""The hands service's stream, free of Zenoh: camera frames in, :class:`HandKeypoints` out
(latest only, bad frames counted: :class:`common.perception.Perception`)."""

from __future__ import annotations

from common.messages import HandKeypoints, RGBDFrame
from common.perception import Perception
from services.hands.node import HandsNode


class HandsService(Perception):
    output = HandKeypoints

    def __init__(self, node: HandsNode, **kw) -> None:
        super().__init__(**kw)
        self.node = node

    def process(self, frame: RGBDFrame) -> HandKeypoints:
        return self.node.process(frame)  # a frame it cannot read: ValueError, counted and dropped
