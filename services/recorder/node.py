"""Recording and replay logic, free of Zenoh: the wiring hands samples in and takes them out."""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import zenoh  # only for key-expression matching of the topic filter, no session

from common import keys
from common.bus import RawSample
from common.config import to_metadata
from common.record import McapSink, channels, read
from services.recorder.config import RecorderConfig, ReplayConfig

log = logging.getLogger("veg.recorder")


class RecorderNode:
    """Writes every sample it is handed to one MCAP file (thread-safe)."""

    def __init__(self, config: RecorderConfig, extra_metadata: dict[str, dict[str, str]] | None = None):
        self.config = config
        meta = {"veg.recorder": {k: v for k, v in to_metadata(config).items() if k != "metadata"}}
        if config.metadata:
            meta["veg.run"] = {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in config.metadata.items()}
        meta.update(extra_metadata or {})
        self._sink = McapSink(config.out, compression=config.compression, chunk_size=config.chunk_size, metadata=meta)
        self._lock = threading.Lock()
        self.started = time.monotonic()

    def patterns(self) -> list[str]:
        return [keys.rig_streams(rig) for rig in self.config.rigs]

    def on_sample(self, sample: RawSample) -> None:
        with self._lock:
            self._sink.write(sample.key, sample.payload, sample.encoding, sample.recv_ns)

    @property
    def messages(self) -> int:
        return self._sink.messages

    def stats(self) -> dict[str, float]:
        secs = max(time.monotonic() - self.started, 1e-9)
        return {"messages": self._sink.messages, "mb": round(self._sink.bytes / 1e6, 1), "mb_s": round(self._sink.bytes / 1e6 / secs, 1)}

    def close(self) -> None:
        with self._lock:
            self._sink.close()


@dataclass
class ReplayStats:
    messages: int = 0
    loops: int = 0


class Player:
    """Plays a recording back through ``publish(key, payload, encoding)``, paced by log time."""

    def __init__(self, config: ReplayConfig):
        if not Path(config.file).is_file():
            raise ValueError(f"no such recording: {config.file}")
        self.config = config
        self._filters = [zenoh.KeyExpr(t) for t in config.topics]
        self.stats = ReplayStats()

    def keys(self) -> list[str]:
        """The (remapped) keys the recording will publish on."""
        return list(dict.fromkeys(self._remap(key) for key, _ in channels(self.config.file) if self._wanted(key)))

    def _wanted(self, key: str) -> bool:
        return not self._filters or any(f.intersects(zenoh.KeyExpr(key)) for f in self._filters)

    def _remap(self, key: str) -> str:
        return keys.remap_rig(key, self.config.rig) if self.config.rig else key

    def run(self, publish: Callable[[str, bytes, str], None], stop: threading.Event | None = None) -> ReplayStats:
        stop = stop or threading.Event()
        while not stop.is_set():
            t0_log = None
            t0_wall = time.monotonic()
            for rec in read(self.config.file):
                if stop.is_set():
                    break
                if not self._wanted(rec.key):
                    continue
                if not self.config.fast:
                    if t0_log is None:
                        t0_log = rec.log_time_ns
                    due = t0_wall + (rec.log_time_ns - t0_log) / 1e9 / self.config.rate
                    delay = due - time.monotonic()
                    if delay > 0 and stop.wait(delay):
                        break
                publish(self._remap(rec.key), rec.payload, rec.encoding)
                self.stats.messages += 1
            self.stats.loops += 1
            if not self.config.loop:
                break
        return self.stats
