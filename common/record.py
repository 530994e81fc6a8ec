"""MCAP files of bus traffic: writing, reading (also of files cut off mid-write), summaries.

One channel per Zenoh key: ``topic`` = key, ``message_encoding`` = ``msgpack``, the schema
named as the message's schema (``veg.RGBDFrame``) with a JSON Schema of its wire map, and
the Zenoh encoding kept in the channel metadata so that replay republishes it unchanged.
``log_time`` is the receive time, ``publish_time`` the header's ``stamp_ns``. Payloads that
are no veg message go on a channel of their own, ``@undecodable/<key>`` (no schema).

A recording is a *series*: ``r.mcap``, then ``r.1.mcap``, ``r.2.mcap`` ... written by a
recorder that was restarted (a recording is never truncated); :func:`series` lists it and
:func:`info` / :func:`read_series` take all of it. A file cut off mid-write (SIGKILL) is
read up to its last complete chunk; :func:`recover` rewrites it as a valid MCAP with summary.
"""

from __future__ import annotations

import io
import json
import logging
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import msgpack
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from common.fields import FieldType, Kind, fields_of
from common.messages import REGISTRY, schema_of_encoding

log = logging.getLogger("veg.record")

MESSAGE_ENCODING = "msgpack"
UNDECODABLE = "@undecodable/"  # topic prefix of the channels of payloads that are no veg message
COMPRESSIONS = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}


def read_header(payload: bytes) -> dict:
    """The header map of a veg payload, read without touching its fields; {} if absent."""
    try:
        up = msgpack.Unpacker(io.BytesIO(payload), read_size=512, raw=False)
        for _ in range(up.read_map_header()):
            name = up.unpack()
            if name == "header":
                header = up.unpack()
                return header if isinstance(header, dict) else {}
            up.skip()
    except Exception:  # noqa: BLE001 - a foreign payload has no header
        return {}
    return {}


def _natural(header: dict, name: str) -> int | None:
    v = header.get(name)
    return v if isinstance(v, int) and not isinstance(v, bool) and v >= 0 else None


def read_stamp_ns(payload: bytes) -> int:
    """The header's ``stamp_ns`` of a veg payload; 0 if absent."""
    return _natural(read_header(payload), "stamp_ns") or 0


def read_seq(payload: bytes) -> int | None:
    """The header's ``seq`` of a veg payload; None if absent."""
    return _natural(read_header(payload), "seq")


class GapCounter:
    """Missing sequence numbers per key: a jump from seq 4 to seq 9 is 4 missing. A seq that
    goes back (a restarted publisher numbers from 0 again) starts afresh, missing nothing.

    ``from_start``: every key's publisher was started after the counting began (``veg demo
    record``), so its first seq should be 0: a first seq of 3 is 3 missing. Otherwise the first
    seq of a key is only a baseline (a recorder that joins running streams misses nothing)."""

    def __init__(self, from_start: bool = False) -> None:
        self.from_start = from_start
        self.last: dict[str, int] = {}
        self.by_key: dict[str, int] = {}

    def see(self, key: str, seq: int | None) -> int:
        """Count ``seq`` on ``key``; returns how many were missing just before it."""
        if seq is None:
            return 0
        last = self.last.get(key, -1 if self.from_start else None)
        self.last[key] = seq
        missing = seq - last - 1 if last is not None and seq > last + 1 else 0
        if missing:
            self.by_key[key] = self.by_key.get(key, 0) + missing
        return missing

    @property
    def total(self) -> int:
        return sum(self.by_key.values())


# --------------------------------------------------------------------------- series


def _part(path: Path) -> tuple[Path, int]:
    """(the series' first file, index) of ``r.mcap`` (0) or ``r.3.mcap`` (3)."""
    stem = path.name[: -len(".mcap")] if path.name.endswith(".mcap") else path.name
    base, dot, n = stem.rpartition(".")
    if dot and n.isdigit() and base:
        return path.with_name(base + ".mcap"), int(n)
    return path, 0


def series(path: str | os.PathLike) -> list[Path]:
    """The files of the series ``path`` starts (``r.mcap``, ``r.1.mcap``, ``r.2.mcap`` ...), in
    order; only those that exist. A numbered part (``r.2.mcap``) names just itself."""
    path = Path(path)
    first, index = _part(path)
    if index:
        return [path] if path.is_file() else []
    stem = first.name[: -len(".mcap")]
    parts = [(0, first)] if first.is_file() else []
    folder = first.parent if str(first.parent) else Path(".")
    if folder.is_dir():
        for p in folder.glob(f"{stem}.*.mcap"):
            base, n = _part(p)
            if n and base.name == first.name:
                parts.append((n, p))
    return [p for _, p in sorted(parts)]


def next_in_series(path: str | os.PathLike) -> tuple[Path, int]:
    """The file a new recording of series ``path`` goes to, and its index: ``path`` itself
    when nothing of the series exists, else the part after the last one."""
    path = Path(path)
    parts = series(path)
    if not parts:
        return path, 0
    last = max(_part(p)[1] for p in parts)
    return path.with_name(f"{path.name[: -len('.mcap')]}.{last + 1}.mcap"), last + 1


def json_schema(cls: type) -> dict[str, Any]:
    """A JSON Schema of the msgpack map a message class encodes to (field types from common.fields)."""

    def of(ft: FieldType) -> dict[str, Any]:
        k = ft.kind
        if k is Kind.ARRAY:
            spec = ft.array
            out: dict[str, Any] = {
                "type": "object",
                "description": f"ndarray dtype={spec.dtypes if spec else 'any'} shape={spec.shape if spec else 'any'}",
                "properties": {"dtype": {"type": "string"}, "shape": {"type": "array", "items": {"type": "integer"}}, "data": {"type": "string", "contentEncoding": "binary"}},
            }
        elif k is Kind.NESTED:
            out = {"type": "object", "properties": {x.name: of(x.type) for x in fields_of(ft.cls)}}  # type: ignore[arg-type]
        elif k is Kind.LIST:
            out = {"type": "array", "items": of(ft.items[0])}
        elif k is Kind.TUPLE:
            out = {"type": "array", "items": of(ft.items[0])} if ft.variadic else {"type": "array", "prefixItems": [of(i) for i in ft.items], "minItems": len(ft.items), "maxItems": len(ft.items)}
        elif k is Kind.ANY:
            out = {}
        else:
            out = {"type": {Kind.BOOL: "boolean", Kind.INT: "integer", Kind.FLOAT: "number", Kind.STR: "string", Kind.DICT: "object"}[k]}
        return {"anyOf": [out, {"type": "null"}]} if ft.optional else out

    walked = {x.name: x.type for x in fields_of(cls)}
    body = {name: of(ft) for name, ft in walked.items() if name != "header"}
    return {
        "title": cls.SCHEMA,
        "type": "object",
        "properties": {
            "schema": {"const": cls.SCHEMA},
            "version": {"const": cls.VERSION},
            "header": of(walked["header"]),
            "fields": {"type": "object", "properties": body},
        },
    }


def check_sink(path: str | os.PathLike, compression: str = "lz4", chunk_size: int = 4 * 1024 * 1024) -> None:
    """What :class:`McapSink` needs, checked without opening anything (a config checks it before
    work starts): a known compression, chunks of at least 1024 bytes, an existing folder."""
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression {compression!r}: expected one of {', '.join(COMPRESSIONS)}")
    if chunk_size < 1024:
        raise ValueError(f"chunk_size {chunk_size} is below 1024 bytes")
    folder = Path(path).parent
    if not folder.is_dir():
        raise ValueError(f"cannot write {path}: folder {folder} does not exist")


class McapSink:
    """Writes bus samples to an MCAP file; registers a schema and channel per new key."""

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        compression: str = "lz4",
        chunk_size: int = 4 * 1024 * 1024,
        metadata: dict[str, dict[str, str]] | None = None,
        flush_every_s: float = 0.5,
        overwrite: bool = False,
    ):
        check_sink(path, compression, chunk_size)
        self.path = Path(path)
        try:
            self._file: BinaryIO = open(self.path, "wb" if overwrite else "xb")
        except FileExistsError:
            raise ValueError(f"{self.path} exists: a recording is never overwritten unless asked (overwrite)") from None
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=COMPRESSIONS[compression])
        self._writer.start(profile="", library="veg")
        for name, data in (metadata or {}).items():
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._flush_every_ns = int(flush_every_s * 1e9)
        self._last_flush = 0
        self.messages = 0
        self.bytes = 0

    def _channel(self, key: str, encoding: str) -> int:
        ch = self._channels.get((key, encoding))
        if ch is not None:
            return ch
        if key.startswith(UNDECODABLE):
            ch = self._writer.register_channel(topic=key, message_encoding="", schema_id=0, metadata={"zenoh_encoding": encoding})
            self._channels[(key, encoding)] = ch
            return ch
        parsed = schema_of_encoding(encoding)
        name = parsed[0] if parsed else ""
        schema_id = 0
        if name:
            if name not in self._schemas:
                cls = REGISTRY.get(name)
                data = json.dumps(json_schema(cls)).encode() if cls else b"{}"
                self._schemas[name] = self._writer.register_schema(name=name, encoding="jsonschema", data=data)
            schema_id = self._schemas[name]
        ch = self._writer.register_channel(
            topic=key, message_encoding=MESSAGE_ENCODING if parsed else "", schema_id=schema_id, metadata={"zenoh_encoding": encoding}
        )
        self._channels[(key, encoding)] = ch
        return ch

    def write(self, key: str, payload: bytes, encoding: str, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """One message on ``key``, its schema from ``encoding`` (the caller has checked that the
        payload is one: see :meth:`write_undecodable` for those that are not)."""
        ch = self._channel(key, encoding)
        stamp = read_stamp_ns(payload) if publish_time_ns is None else publish_time_ns
        self._writer.add_message(channel_id=ch, log_time=log_time_ns, publish_time=stamp or log_time_ns, data=payload, sequence=self.messages & 0xFFFFFFFF)
        self.messages += 1
        self.bytes += len(payload)
        if log_time_ns - self._last_flush > self._flush_every_ns:
            self._last_flush = log_time_ns
            self._file.flush()

    def write_undecodable(self, key: str, payload: bytes, encoding: str, log_time_ns: int) -> None:
        """A payload received on ``key`` that is no veg message: on channel ``@undecodable/<key>``."""
        self.write(UNDECODABLE + key, payload, encoding, log_time_ns, log_time_ns)

    @property
    def closed(self) -> bool:
        return self._file.closed

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def close(self) -> None:
        if not self._file.closed:
            self._writer.finish()
            self._file.close()

    def __enter__(self) -> "McapSink":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


@dataclass
class Recorded:
    key: str
    payload: bytes
    encoding: str
    log_time_ns: int
    publish_time_ns: int
    schema: str


def _iter(reader: Any, topics: list[str] | None) -> Iterator[Recorded]:
    for schema, channel, msg in reader.iter_messages(topics=topics, log_time_order=False):
        yield Recorded(
            key=channel.topic,
            payload=msg.data,
            encoding=channel.metadata.get("zenoh_encoding", ""),
            log_time_ns=msg.log_time,
            publish_time_ns=msg.publish_time,
            schema=schema.name if schema else "",
        )


def read(path: str | os.PathLike, topics: Iterable[str] | None = None) -> Iterator[Recorded]:
    """Every message of an MCAP file in file order; a file cut off mid-write is read up to its
    last complete chunk (a warning says where it stopped)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such recording: {path}")
    topic_list = list(topics) if topics else None
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True)
        count = 0
        try:
            for rec in _iter(reader, topic_list):
                count += 1
                yield rec
        except (McapError, EOFError, ValueError, struct.error) as e:
            log.warning("%s ends early after %d messages (cut off while recording?): %s %s", path, count, type(e).__name__, e)


def channels(path: str | os.PathLike) -> list[tuple[str, str]]:
    """(key, schema) of every channel, in the order they were registered: from the file's
    summary when it has one, else (a cut-off file) by reading its messages."""
    with open(path, "rb") as f:
        try:
            summary = make_reader(f).get_summary()
        except Exception:  # noqa: BLE001 - no summary section: a cut-off file
            summary = None
    if summary is not None:
        return [(c.topic, summary.schemas[c.schema_id].name if c.schema_id in summary.schemas else "") for _, c in sorted(summary.channels.items())]
    seen: dict[tuple[str, str], None] = {}
    for rec in read(path):
        seen.setdefault((rec.key, rec.schema))
    return list(seen)


def read_series(path: str | os.PathLike, topics: Iterable[str] | None = None) -> Iterator[Recorded]:
    """Every message of the series ``path`` starts (see :func:`series`), file after file."""
    parts = series(path)
    if not parts:
        raise FileNotFoundError(f"no such recording: {path}")
    for part in parts:
        yield from read(part, topics)


def cut_off(path: str | os.PathLike) -> bool:
    """Whether ``path`` lacks a readable summary (cut off while recording)."""
    with open(path, "rb") as f:
        try:
            make_reader(f).get_summary()
        except Exception:  # noqa: BLE001 - the mcap library raises several types for a cut-off file
            return True
    return False


def _records(f: BinaryIO, stopped: list[str], chunks: bool = False) -> Iterator[Any]:
    """The records of an MCAP file up to where it was cut off (``chunks``: chunks as they are,
    not opened); why they stop early is appended to ``stopped``."""
    try:
        yield from StreamReader(f, emit_chunks=chunks, validate_crcs=True).records
    except Exception as e:  # noqa: BLE001 - a cut-off file ends in any of several errors
        stopped.append(f"{type(e).__name__}: {e}")


@dataclass
class Recovered:
    messages: int
    channels: int
    stopped: str  # why the input's records end early; "" when it was complete


def recover(src: str | os.PathLike, dst: str | os.PathLike) -> Recovered:
    """Rewrite ``src`` (cut off mid-write, say by SIGKILL) as ``dst``: a valid MCAP file with a
    summary and index, holding every schema, channel, message and metadata record up to the
    last complete chunk. ``dst`` must not exist."""
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise FileNotFoundError(f"no such recording: {src}")
    if dst.exists():
        raise FileExistsError(f"{dst} exists: choose a new name for the recovered file")
    stopped: list[str] = []
    schemas: dict[int, int] = {}
    chans: dict[int, int] = {}
    messages = 0
    with open(src, "rb") as f, open(dst, "xb") as out:
        w = Writer(out, compression=CompressionType.LZ4)
        w.start(profile="", library="veg recover")
        for r in _records(f, stopped):
            if isinstance(r, Schema):
                schemas[r.id] = w.register_schema(name=r.name, encoding=r.encoding, data=r.data)
            elif isinstance(r, Channel):
                chans[r.id] = w.register_channel(topic=r.topic, message_encoding=r.message_encoding, schema_id=schemas.get(r.schema_id, 0), metadata=dict(r.metadata))
            elif isinstance(r, Message) and r.channel_id in chans:
                w.add_message(channel_id=chans[r.channel_id], log_time=r.log_time, publish_time=r.publish_time, data=r.data, sequence=r.sequence)
                messages += 1
            elif isinstance(r, Metadata):
                w.add_metadata(r.name, dict(r.metadata))
            elif isinstance(r, Attachment):
                w.add_attachment(create_time=r.create_time, log_time=r.log_time, name=r.name, media_type=r.media_type, data=r.data)
        w.add_metadata("veg.recovered", {"from": str(src), "messages": str(messages), "stopped": stopped[0] if stopped else "complete"})
        w.finish()
    return Recovered(messages, len(chans), stopped[0] if stopped else "")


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
        return {r.name: dict(r.metadata) for r in _records(f, [], chunks=True) if isinstance(r, Metadata)}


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
