"""``veg info``: what a recording and the rest of its series hold, per channel and per file."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Metadata

from common.recording.channel import UNDECODABLE, VIEW_PREFIX
from common.recording.gaps import GapCounter
from common.recording.header import read_seq
from common.recording.reader import cut_off, read, read_records
from common.recording.series import series

MCAP_MAGIC = b"\x89MCAP0\r\n"  # the first bytes of every MCAP file (its specification)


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
    def view(self) -> bool:
        """A Foxglove view channel (common.views.convert: its topic starts with ``/``), not bus traffic."""
        return self.key.startswith(VIEW_PREFIX)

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
        """Messages of the bus's channels (Foxglove views not counted: :attr:`views`)."""
        return sum(c.count for c in self.channels if not c.view)

    @property
    def views(self) -> int:
        return sum(c.count for c in self.channels if c.view)

    @property
    def gaps(self) -> int:
        return sum(c.gaps for c in self.channels)

    @property
    def duration_s(self) -> float:
        if not self.channels:
            return 0.0
        return (max(c.last_ns for c in self.channels) - min(c.first_ns for c in self.channels)) / 1e9


def read_metadata(path: Path, complete: bool) -> dict[str, dict[str, str]]:
    """The metadata records of one file (``complete``: read from its summary, else scanned)."""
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
    for part in parts:
        with open(part, "rb") as f:
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:  # a cut-off recording still starts as MCAP does
                raise ValueError(f"{part}: not an MCAP recording (it does not start with the MCAP magic)")
    result = RecordingInfo(str(path))
    chans: dict[str, ChannelInfo] = {}
    gaps = GapCounter()
    for part in parts:
        pinfo = PartInfo(str(part))
        pinfo.complete = not cut_off(part)
        pinfo.metadata = read_metadata(part, pinfo.complete)
        if part == parts[0] and pinfo.metadata.get("veg.recorder", {}).get("from_start") == "true":
            gaps.from_start = True  # the recorder was up before the publishers (see GapCounter)
        for rec in read(part, views=True):
            c = chans.get(rec.key)
            if c is None:
                c = chans[rec.key] = ChannelInfo(rec.key, rec.schema, rec.encoding, first_ns=rec.log_time_ns)
            c.count += 1
            c.bytes += len(rec.payload)
            c.first_ns = min(c.first_ns, rec.log_time_ns)
            c.last_ns = max(c.last_ns, rec.log_time_ns)
            if rec.key.startswith(VIEW_PREFIX):  # a Foxglove view: no veg header, not a bus message
                continue
            if rec.schema:
                gaps.see(rec.key, read_seq(rec.payload))
            pinfo.messages += 1
        result.parts.append(pinfo)
    for key, c in chans.items():  # what is missing at the end (a late one arrived is not)
        c.gaps = gaps.by_key.get(key, 0)
    result.channels = sorted(chans.values(), key=lambda c: (c.view, c.key))  # the bus's channels, then the views
    result.metadata = result.parts[0].metadata
    return result


def demonstration_run(path: str | os.PathLike) -> dict:
    """What ``veg demo record`` wrote into a recording's ``veg.run`` metadata (``task``, ``seed``,
    ``variation``) and its camera keys (``cameras``: camera -> key), without scanning its messages;
    ValueError naming what is missing."""
    from common.recording.reader import channels

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such recording")
    with open(path, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise ValueError(f"{path}: not a readable MCAP recording (it does not start as an MCAP file does)")
    try:
        meta = read_metadata(path, not cut_off(path)).get("veg.run", {})
        keys = [k for k, _ in channels(path)]
    except Exception as e:  # noqa: BLE001 - any reader error is "not a recording"
        raise ValueError(f"{path}: not a readable MCAP recording: {e}") from None
    if "task" not in meta:
        raise ValueError(f"{path}: no veg.run metadata (task, seed, variation): not a recording of veg demo record")
    cams = {k.split("/")[3]: k for k in keys if k.count("/") == 4 and k.split("/")[2] == "camera" and k.endswith("/rgbd")}
    return {"task": meta["task"], "seed": int(meta.get("seed", 0)), "variation": json.loads(meta.get("variation") or "{}"),
            "cameras": cams}
