"""MCAP files of bus traffic: writing, reading (also of files cut off mid-write), summaries.

One channel per Zenoh key: ``topic`` = key, ``message_encoding`` = ``msgpack``, the schema
named as the message's schema (``veg.RGBDFrame``) with a JSON Schema of its wire map, and
the Zenoh encoding kept in the channel metadata so that replay republishes it unchanged.
``log_time`` is the receive time, ``publish_time`` the header's ``stamp_ns``.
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
from mcap.writer import CompressionType, Writer

from common.fields import FieldType, Kind, fields_of
from common.messages import REGISTRY, schema_of_encoding

log = logging.getLogger("veg.record")

MESSAGE_ENCODING = "msgpack"
COMPRESSIONS = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}


def read_stamp_ns(payload: bytes) -> int:
    """The header's ``stamp_ns`` of a veg payload, read without touching its fields; 0 if absent."""
    try:
        up = msgpack.Unpacker(io.BytesIO(payload), read_size=512, raw=False)
        for _ in range(up.read_map_header()):
            name = up.unpack()
            if name == "header":
                header = up.unpack()
                stamp = header.get("stamp_ns", 0) if isinstance(header, dict) else 0
                return stamp if isinstance(stamp, int) and stamp >= 0 else 0
            up.skip()
    except Exception:  # noqa: BLE001 - a foreign payload has no stamp
        return 0
    return 0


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
    ):
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression {compression!r}: expected one of {', '.join(COMPRESSIONS)}")
        if chunk_size < 1024:
            raise ValueError(f"chunk_size {chunk_size} is below 1024 bytes")
        self.path = Path(path)
        if self.path.parent and not self.path.parent.exists():
            raise ValueError(f"cannot write {self.path}: folder {self.path.parent} does not exist")
        self._file: BinaryIO = open(self.path, "wb")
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
        ch = self._channel(key, encoding)
        stamp = read_stamp_ns(payload) if publish_time_ns is None else publish_time_ns
        self._writer.add_message(channel_id=ch, log_time=log_time_ns, publish_time=stamp or log_time_ns, data=payload, sequence=self.messages & 0xFFFFFFFF)
        self.messages += 1
        self.bytes += len(payload)
        if log_time_ns - self._last_flush > self._flush_every_ns:
            self._last_flush = log_time_ns
            self._file.flush()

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


@dataclass
class ChannelInfo:
    key: str
    schema: str
    encoding: str
    count: int = 0
    bytes: int = 0
    first_ns: int = 0
    last_ns: int = 0

    @property
    def rate_hz(self) -> float:
        span = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


@dataclass
class RecordingInfo:
    path: str
    channels: list[ChannelInfo] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = True

    @property
    def messages(self) -> int:
        return sum(c.count for c in self.channels)

    @property
    def duration_s(self) -> float:
        if not self.channels:
            return 0.0
        return (max(c.last_ns for c in self.channels) - min(c.first_ns for c in self.channels)) / 1e9


def info(path: str | os.PathLike) -> RecordingInfo:
    """Channels, schemas, counts, rates and duration of a recording (scans the messages)."""
    path = Path(path)
    result = RecordingInfo(str(path))
    chans: dict[str, ChannelInfo] = {}
    for rec in read(path):
        c = chans.get(rec.key)
        if c is None:
            c = chans[rec.key] = ChannelInfo(rec.key, rec.schema, rec.encoding, first_ns=rec.log_time_ns)
        c.count += 1
        c.bytes += len(rec.payload)
        c.first_ns = min(c.first_ns, rec.log_time_ns)
        c.last_ns = max(c.last_ns, rec.log_time_ns)
    result.channels = sorted(chans.values(), key=lambda c: c.key)
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            for m in reader.iter_metadata():
                result.metadata[m.name] = dict(m.metadata)
        except Exception:  # noqa: BLE001 - no summary: a cut-off file
            result.complete = False
    return result
