"""``veg info``: what a recording and the rest of its series hold, per channel and per file."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Metadata

from common.recording.channel import UNDECODABLE
from common.recording.gaps import GapCounter
from common.recording.header import read_seq
from common.recording.reader import cut_off, read, read_records
from common.recording.series import series


@dataclass
class ChannelInfo:
    key: str
    schema: str
    encoding: str
    count: int = 0
    bytes: int = 0
    first_ns: int = 0
    last_ns: int = 0
    gaps: int = 0  # missing header sequence numbers

    @property
    def undecodable(self) -> bool:
        return self.key.startswith(UNDECODABLE)

    @property
    def rate_hz(self) -> float:
        span = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


@dataclass
class PartInfo:
    path: str
    messages: int = 0
    complete: bool = True
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)


@dataclass
class RecordingInfo:
    path: str
    channels: list[ChannelInfo] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)  # the first file's
    parts: list[PartInfo] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        """False when a file of the series was cut off (``veg recover`` gives it a summary)."""
        return all(p.complete for p in self.parts)

    @property
    def messages(self) -> int:
        return sum(c.count for c in self.channels)

    @property
    def gaps(self) -> int:
        return sum(c.gaps for c in self.channels)

    @property
    def duration_s(self) -> float:
        if not self.channels:
            return 0.0
        return (max(c.last_ns for c in self.channels) - min(c.first_ns for c in self.channels)) / 1e9


def _metadata(path: Path, complete: bool) -> dict[str, dict[str, str]]:
    with open(path, "rb") as f:
        if complete:
            return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
        return {r.name: dict(r.metadata) for r in read_records(f, [], chunks=True) if isinstance(r, Metadata)}


def info(path: str | os.PathLike) -> RecordingInfo:
    """Channels, schemas, counts, rates, missing sequence numbers and duration of a recording
    and the rest of its series (scans the messages)."""
    path = Path(path)
    parts = series(path)
    if not parts:
        raise FileNotFoundError(f"no such recording: {path}")
    result = RecordingInfo(str(path))
    chans: dict[str, ChannelInfo] = {}
    gaps = GapCounter()
    for part in parts:
        pinfo = PartInfo(str(part))
        pinfo.complete = not cut_off(part)
        pinfo.metadata = _metadata(part, pinfo.complete)
        if part == parts[0] and pinfo.metadata.get("veg.recorder", {}).get("from_start") == "true":
            gaps.from_start = True  # the recorder was up before the publishers (see GapCounter)
        for rec in read(part):
            c = chans.get(rec.key)
            if c is None:
                c = chans[rec.key] = ChannelInfo(rec.key, rec.schema, rec.encoding, first_ns=rec.log_time_ns)
            c.count += 1
            c.bytes += len(rec.payload)
            c.first_ns = min(c.first_ns, rec.log_time_ns)
            c.last_ns = max(c.last_ns, rec.log_time_ns)
            if rec.schema:
                c.gaps += gaps.see(rec.key, read_seq(rec.payload))
            pinfo.messages += 1
        result.parts.append(pinfo)
    result.channels = sorted(chans.values(), key=lambda c: c.key)
    result.metadata = result.parts[0].metadata
    return result
