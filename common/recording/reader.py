"""Reading recordings: messages in file order, channels, whole series, and files cut off
mid-write (SIGKILL), which are read up to their last complete chunk."""

from __future__ import annotations

import logging
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.stream_reader import StreamReader

from common.recording.channel import VIEW_PREFIX
from common.recording.series import series

log = logging.getLogger("veg.record")


@dataclass
class Recorded:
    key: str
    payload: bytes
    encoding: str
    log_time_ns: int
    publish_time_ns: int
    schema: str


def _iter(reader: Any, topics: list[str] | None, views: bool) -> Iterator[Recorded]:
    for schema, channel, msg in reader.iter_messages(topics=topics, log_time_order=False):
        if not views and channel.topic.startswith(VIEW_PREFIX):
            continue
        yield Recorded(
            key=channel.topic,
            payload=msg.data,
            encoding=channel.metadata.get("zenoh_encoding", ""),
            log_time_ns=msg.log_time,
            publish_time_ns=msg.publish_time,
            schema=schema.name if schema else "",
        )


def read(path: str | os.PathLike, topics: Iterable[str] | None = None, views: bool = False) -> Iterator[Recorded]:
    """Every message of an MCAP file in file order, the bus's traffic only unless ``views`` (the
    Foxglove view channels, common.views: topics starting with ``/``); a file cut off mid-write is
    read up to its last complete chunk (a warning says where it stopped)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such recording: {path}")
    topic_list = list(topics) if topics else None
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True)
        count = 0
        try:
            for rec in _iter(reader, topic_list, views):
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


def read_series(path: str | os.PathLike, topics: Iterable[str] | None = None, views: bool = False) -> Iterator[Recorded]:
    """Every message of the series ``path`` starts (see :func:`series`), file after file (as :func:`read`)."""
    parts = series(path)
    if not parts:
        raise FileNotFoundError(f"no such recording: {path}")
    for part in parts:
        yield from read(part, topics, views)


def cut_off(path: str | os.PathLike) -> bool:
    """Whether ``path`` lacks a readable summary (cut off while recording)."""
    with open(path, "rb") as f:
        try:
            make_reader(f).get_summary()
        except Exception:  # noqa: BLE001 - the mcap library raises several types for a cut-off file
            return True
    return False


def read_records(f: BinaryIO, stopped: list[str], chunks: bool = False) -> Iterator[Any]:
    """The records of an MCAP file up to where it was cut off (``chunks``: chunks as they are,
    not opened); why they stop early is appended to ``stopped``."""
    try:
        yield from StreamReader(f, emit_chunks=chunks, validate_crcs=True).records
    except Exception as e:  # noqa: BLE001 - a cut-off file ends in any of several errors
        stopped.append(f"{type(e).__name__}: {e}")

