"""Reading Foxglove views back as a viewer does: each message decoded with the schema its channel
registered in the file (protobuf from its FileDescriptorSet, JSON as JSON), never with the code
that wrote it (``veg export still``, the tests)."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

from common.recording.channel import VIEW_PREFIX


def message_class(name: str, data: bytes):
    """The protobuf class of ``name`` built from a schema record's FileDescriptorSet."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def read_views(path: str | Path, topics: Iterable[str] | None = None) -> dict[str, list[tuple[int, object]]]:
    """topic -> [(log_time_ns, decoded)] of every view channel (topics starting with ``/``), or of
    ``topics``; ValueError for a view channel whose encodings are not protobuf or JSON."""
    from mcap.reader import make_reader

    want = set(topics) if topics is not None else None
    out: dict[str, list[tuple[int, object]]] = {}
    classes: dict[int, object] = {}
    with open(path, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(topics=list(want) if want else None, log_time_order=True):
            if not channel.topic.startswith(VIEW_PREFIX):
                continue
            if channel.message_encoding == "json" and schema is not None and schema.encoding == "jsonschema":
                value = json.loads(msg.data)
            elif channel.message_encoding == "protobuf" and schema is not None and schema.encoding == "protobuf":
                if schema.id not in classes:
                    classes[schema.id] = message_class(schema.name, schema.data)
                value = classes[schema.id].FromString(msg.data)
            else:
                raise ValueError(f"{path}: view channel {channel.topic} is {channel.message_encoding!r} with a "
                                 f"{schema.encoding if schema else 'missing'!r} schema: expected protobuf or json")
            out.setdefault(channel.topic, []).append((msg.log_time, value))
    return out
