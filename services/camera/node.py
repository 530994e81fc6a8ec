"""Frame sources of the camera service, free of Zenoh.

The file sources (:class:`~common.frame_sources.FolderSource`, a folder of colour and depth
images; :class:`~common.frame_sources.RecordingSource`, one camera's frames in an MCAP
recording) live in ``common/frame_sources.py``, shared with the objects trainer. Here:

* :class:`SimSource`: renders asked of the simulator service (``render`` is injected: the wiring
  calls ``SIM.render``, whose declared errors come back as classes: ``NoEpisode`` means wait).
* :func:`make_source` (the source a ``CameraConfig`` names) and :func:`run` (publish, paced).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator

from common.errors import RpcTimeout
from common.frame_sources import FolderSource, FrameSource, RecordingSource, SourceError
from common.messages import RGBDFrame
from common.procedures import NoEpisode

log = logging.getLogger("veg.camera")
RATE_WINDOW_S = 5.0  # s: the window over which the camera checks it holds its rate
SLOW_SHARE = 0.8  # below this share of the asked rate it warns (once)


class SimSource(FrameSource):
    """Renders of the simulator. Until it is up and has an episode, the source waits and
    says so now and then; a request the simulator rejects (an unknown camera) ends it."""

    def __init__(self, render: Callable[[str], RGBDFrame], camera: str, stop: threading.Event | None = None, retry_s: float = 0.5):
        self.render, self.camera, self.retry_s = render, camera, retry_s
        self.stop = stop or threading.Event()
        self.waits = 0

    def frames(self) -> Iterator[RGBDFrame]:
        while not self.stop.is_set():
            try:
                yield self.render(self.camera)
            except NoEpisode as e:
                self._wait(f"the simulator has no episode yet ({e})")
            except RpcTimeout as e:
                self._wait(str(e))

    def _wait(self, why: str) -> None:
        if self.waits % 20 == 0:
            log.info("waiting: %s", why)
        self.waits += 1
        self.stop.wait(self.retry_s)


def make_source(config, render: Callable[[str], RGBDFrame] | None = None, stop: threading.Event | None = None) -> FrameSource:
    if config.source == "folder":
        return FolderSource(config.folder, config.camera, config.loop)
    if config.source == "recording":
        return RecordingSource(config.recording, config.camera, config.loop)
    if render is None:
        raise SourceError("the sim source needs a render function")
    return SimSource(render, config.camera, stop)


def run(source: FrameSource, publish: Callable[[RGBDFrame], None], stop: threading.Event, rate_hz: float, count: int = 0) -> int:
    """Publish the source's frames (paced at ``rate_hz`` where the source is) until it ends, ``count``, or ``stop``.

    Pacing is from now: a frame that comes more than a period late (the source waited for the
    simulator, say) restarts the schedule, so no burst follows to "catch up" on missed frames.
    A paced source that cannot hold the rate (under :data:`SLOW_SHARE` of it over the first
    :data:`RATE_WINDOW_S` s) is warned about once, with the rate it holds.
    """
    n, period, due = 0, 1.0 / rate_hz, None
    start, warned = time.monotonic(), not source.paced
    for frame in source.frames():
        if stop.is_set():
            break
        now = time.monotonic()
        if not warned and now - start >= RATE_WINDOW_S:
            warned = True
            held = n / (now - start)
            if held < SLOW_SHARE * rate_hz:
                log.warning("publishing %.1f frames/s, below the %.1f asked: the source (the simulator's render, "
                            "on a loaded CPU) is slower; lower --rate-hz or free the CPU", held, rate_hz)
        if due is None or now - due > period:
            due = now
        publish(frame)
        n += 1
        if count and n >= count:
            break
        due += period
        if source.paced and stop.wait(max(due - time.monotonic(), 0.0)):
            break
    return n
