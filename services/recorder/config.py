"""Settings of the recorder and of replay."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from common import keys
from common.recording.sink import COMPRESSIONS, check_sink


def check_key_expr(expr: str, what: str) -> None:
    """ValueError unless ``expr`` is a Zenoh key expression (named with the setting ``what``)."""
    from common.bus_config import key_expr_problem

    reason = key_expr_problem(expr)
    if reason is not None:
        raise ValueError(f"{what}: {expr!r} is not a Zenoh key expression ({reason})")


DEFAULT_OUT = "out/veg.mcap"  # beside every other output (out/imitate-<task>/, out/bench-*)


@dataclass(frozen=True)
class RecorderConfig:
    out: str = field(default=DEFAULT_OUT, metadata={"help": "MCAP file to write; if it exists, the next of its series (veg.1.mcap, veg.2.mcap ...); "
                                                          "the default's folder out/ is made if missing, a folder you name must exist"})
    overwrite: bool = field(default=False, metadata={"help": "replace the file and delete the rest of its series instead (never under a restarting launcher)"})
    rigs: tuple[str, ...] = field(default=("demo", "robot"), metadata={"help": "rigs to record (veg/<rig>/**)"})
    topics: tuple[str, ...] = field(default=(), metadata={"help": "record these key expressions instead of the rigs' (e.g. 'veg/robot/camera/**')"})
    exclude: tuple[str, ...] = field(default=(), metadata={"help": "leave out keys these key expressions match (e.g. 'veg/*/camera/*/rgbd'), counted as excluded"})
    split_mb: float = field(default=0.0, metadata={"help": "start the next file of the series once this many MB are written (0: never)"})
    split_s: float = field(default=0.0, metadata={"help": "start the next file of the series after this many seconds (0: never)"})
    views: bool = field(default=True, metadata={"help": "write Foxglove views beside the msgpack channels (camera images, calibration, transforms, "
                                                         "annotations, the graph in 3D, the cost as JSON: common/views/convert.py); --no-views: the bus traffic only"})
    view_images: str = field(default="raw", metadata={"help": "the colour image in the views: as it is, or compressed (jpeg, png) to keep files small",
                                                       "choices": ("raw", "jpeg", "png")})
    compression: str = field(default="lz4", metadata={"help": "chunk compression", "choices": tuple(COMPRESSIONS)})
    chunk_size: int = field(default=4 * 1024 * 1024, metadata={"help": "bytes per MCAP chunk"})
    queue: int = field(default=512, metadata={"help": "messages held while the writer catches up; beyond it they are dropped and counted"})
    queue_mb: float = field(default=256.0, metadata={"help": "megabytes held while the writer catches up; beyond it messages are dropped and counted"})
    max_message_mb: float = field(default=64.0, metadata={"help": "larger messages are not recorded (counted as oversized)"})
    metadata: dict = field(default_factory=dict, metadata={"help": "extra MCAP metadata (record 'veg.run'), as a JSON object"})
    from_start: bool = field(default=False, metadata={"help": "the recorder is up before the publishers of what it records (veg demo record): "
                                                                "a key's first message should be seq 0: one lost on the way is fetched from its publisher's history, "
                                                                "what is not there counts as gaps"})

    def __post_init__(self) -> None:
        if not self.out.endswith(".mcap"):
            raise ValueError(f"out {self.out!r}: the recording's name must end in .mcap")
        if not self.rigs:
            raise ValueError("rigs: name at least one rig to record")
        for rig in self.rigs:
            keys.check_rig(rig)
        if self.out == DEFAULT_OUT:
            os.makedirs(os.path.dirname(DEFAULT_OUT), exist_ok=True)
        check_sink(self.out, self.compression, self.chunk_size)  # the sink's own checks, before work
        for name, exprs in (("topics", self.topics), ("exclude", self.exclude)):
            for expr in exprs:
                check_key_expr(expr, name)
        if not (self.split_mb >= 0 and self.split_s >= 0):
            raise ValueError(f"split_mb {self.split_mb}, split_s {self.split_s}: must not be negative (0: no split)")
        if self.queue < 1:
            raise ValueError(f"queue {self.queue}: at least 1")
        if not self.queue_mb > 0:
            raise ValueError(f"queue_mb {self.queue_mb}: must be positive")
        if not 0 < self.max_message_mb <= self.queue_mb:
            raise ValueError(f"max_message_mb {self.max_message_mb}: must be positive and at most queue_mb ({self.queue_mb})")


@dataclass(frozen=True)
class ReplayConfig:
    file: str = field(default="", metadata={"help": "MCAP file to replay"})
    rate: float = field(default=1.0, metadata={"help": "speed multiplier on the recorded log times"})
    fast: bool = field(default=False, metadata={"help": "ignore the recorded timing: as fast as the subscribers take it"})
    topics: tuple[str, ...] = field(default=(), metadata={"help": "replay only these keys (Zenoh key expressions)"})
    loop: bool = field(default=False, metadata={"help": "start again at the end"})
    rig: str | None = field(default=None, metadata={"help": "republish on this rig instead (veg/robot/... -> veg/<rig>/...)"})
    wait_s: float = field(default=2.0, metadata={"help": "seconds to wait for a subscriber before the first message"})
    start_s: float = field(default=0.0, metadata={"help": "begin this many seconds (log time) after the recording's first message"})
    remap: tuple[str, ...] = field(default=(), metadata={"help": "OLD=NEW: republish keys that start with the key OLD under NEW instead "
                                                              "(whole chunks: veg/robot/camera/front=veg/robot/camera/left); after --rig"})
    pause: bool = field(default=False, metadata={"help": "start held: nothing goes out until `veg call replay.resume` (`veg call replay.pause` holds it again)"})

    def __post_init__(self) -> None:
        if not self.file:
            raise ValueError("file: name the MCAP file to replay")
        if not self.rate > 0:
            raise ValueError(f"rate {self.rate}: must be positive")
        if self.rig is not None:
            keys.check_rig(self.rig)
        if self.wait_s < 0:
            raise ValueError(f"wait_s {self.wait_s}: must not be negative")
        if not self.start_s >= 0:
            raise ValueError(f"start_s {self.start_s}: must not be negative")
        for rule in self.remap:
            old, sep, new = rule.partition("=")
            if not sep or not old or not new:
                raise ValueError(f"remap {rule!r}: expected OLD=NEW (two keys)")
            for side, k in (("OLD", old), ("NEW", new)):
                check_key_expr(k, f"remap {side}")
                if any(c in k for c in "*$?#"):
                    raise ValueError(f"remap {rule!r}: {side} must be a key, not a pattern")

    def remaps(self) -> list[tuple[str, str]]:
        """(old, new) key prefixes, the longest first (the most specific rule wins)."""
        return sorted((tuple(r.split("=", 1)) for r in self.remap), key=lambda p: -len(p[0]))  # type: ignore[misc]
