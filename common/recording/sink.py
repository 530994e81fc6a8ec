"""Writing bus samples to an MCAP file: a schema and a channel per new key (the layout of
:mod:`common.recording.channel`), the file flushed every ``flush_every_s``."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, BinaryIO

from mcap.writer import CompressionType, Writer

from common.messages import REGISTRY, schema_of_encoding
from common.recording.channel import MESSAGE_ENCODING, UNDECODABLE
from common.recording.header import read_stamp_ns
from common.recording.schema import json_schema

COMPRESSIONS = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}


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
        flush_every_s: float = 1.0,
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
        self._view_channels: dict[tuple[str, str], int] = {}
        self.views = 0  # Foxglove view messages written (common.views.convert), not counted in ``messages``
        self._flush_every_ns = int(flush_every_s * 1e9)
        self._last_flush = 0
        self._unflushed = False
        self.flushes = 0  # chunks written out by flush()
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
        self._unflushed = True
        if log_time_ns - self._last_flush > self._flush_every_ns:
            self._last_flush = log_time_ns
            self.flush()

    def write_views(self, key: str, msg: Any, log_time_ns: int, images: str = "raw") -> None:
        """The Foxglove views of ``msg`` (received on ``key``: :func:`common.views.convert.views_of`),
        each on its view channel, at the source message's log time."""
        from common.views.convert import schema_record, views_of

        stamp = msg.header.stamp_ns or log_time_ns
        for v in views_of(key, msg, images):
            ch = self._view_channels.get((v.topic, v.schema))
            if ch is None:
                if v.schema not in self._schemas:
                    name, enc, data = schema_record(v.schema)
                    self._schemas[v.schema] = self._writer.register_schema(name=name, encoding=enc, data=data)
                ch = self._writer.register_channel(topic=v.topic, message_encoding="json" if v.json else "protobuf",
                                                   schema_id=self._schemas[v.schema], metadata={"veg_view_of": key})
                self._view_channels[(v.topic, v.schema)] = ch
            self._writer.add_message(channel_id=ch, log_time=log_time_ns, publish_time=stamp, data=v.data, sequence=self.views & 0xFFFFFFFF)
            self.views += 1
            self.bytes += len(v.data)
        self._unflushed = True

    def write_views_of(self, key: str, payload: bytes, encoding: str, log_time_ns: int, images: str = "raw") -> bool | None:
        """The Foxglove views of a payload not yet decoded: None when its schema has no views, False
        when it does not decode or cannot be drawn (nothing written), True when written."""
        from common.messages import DecodeError, decode
        from common.views.convert import has_views

        parsed = schema_of_encoding(encoding)
        cls = REGISTRY.get(parsed[0]) if parsed else None
        if cls is None or not has_views(cls.SCHEMA):
            return None
        if parsed[1] != cls.VERSION:
            return False
        try:
            self.write_views(key, decode(payload, cls, key=key), log_time_ns, images)
        except (DecodeError, ValueError, TypeError):
            return False
        return True

    def flush(self) -> None:
        """End the chunk in progress and write it out (a SIGKILL keeps what was flushed: readers
        read up to the last complete chunk); a no-op when nothing was written since the last."""
        if self._unflushed and not self._file.closed:
            self._writer.flush()
            self._unflushed = False
            self.flushes += 1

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
