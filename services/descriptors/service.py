"""The descriptors service's stream, free of Zenoh: camera frames in, :class:`DescriptorImage` out
(latest only, bad frames counted: :class:`common.perception.Perception`)."""

from __future__ import annotations

from common.messages import DescriptorImage, RGBDFrame
from common.perception import Perception
from services.descriptors.node import DescriptorsNode


class DescriptorsService(Perception):
    output = DescriptorImage

    def __init__(self, node: DescriptorsNode, **kw) -> None:
        super().__init__(**kw)
        self.node = node

    def process(self, frame: RGBDFrame) -> DescriptorImage:
        return self.node.process(frame)

    def extra_stats(self) -> dict:
        return self.node.stats.as_dict()
