"""The descriptors service's stream, free of Zenoh: camera frames in, one :class:`DescriptorImage`
out per frame (``DescriptorsNode.process``; its stats logged with the pipeline's). Latest only, bad
frames counted, the source frame's header: :class:`common.perception.Perception`."""

from __future__ import annotations

from common.messages import DescriptorImage
from common.perception import Perception


class DescriptorsService(Perception):
    output = DescriptorImage
