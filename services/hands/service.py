"""The hands service's stream, free of Zenoh: camera frames in, :class:`HandKeypoints` out, one per
frame ``HandsNode.process`` reads (a frame it cannot read raises ValueError: counted and dropped).
Latest only, malformed payloads counted, the source frame's header: :class:`common.perception.Perception`."""

from __future__ import annotations

from common.messages import HandKeypoints
from common.perception import Perception


class HandsService(Perception):
    output = HandKeypoints
