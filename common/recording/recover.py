"""``veg recover``: a file cut off mid-write rewritten as a complete MCAP file."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from common.recording.channel import VIEW_PREFIX
from common.recording.reader import read_records


@dataclass
class Recovered:
    messages: int  # the bus's messages
    channels: int
    stopped: str  # why the input's records end early; "" when it was complete
    views: int = 0  # messages of the Foxglove view channels (kept too)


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
    messages = views = 0
    view_channels: set[int] = set()
    with open(src, "rb") as f, open(dst, "xb") as out:
        w = Writer(out, compression=CompressionType.LZ4)
        w.start(profile="", library="veg recover")
        for r in read_records(f, stopped):
            if isinstance(r, Schema):
                schemas[r.id] = w.register_schema(name=r.name, encoding=r.encoding, data=r.data)
            elif isinstance(r, Channel):
                if r.topic.startswith(VIEW_PREFIX):
                    view_channels.add(r.id)
                chans[r.id] = w.register_channel(topic=r.topic, message_encoding=r.message_encoding, schema_id=schemas.get(r.schema_id, 0), metadata=dict(r.metadata))
            elif isinstance(r, Message) and r.channel_id in chans:
                w.add_message(channel_id=chans[r.channel_id], log_time=r.log_time, publish_time=r.publish_time, data=r.data, sequence=r.sequence)
                if r.channel_id in view_channels:
                    views += 1
                else:
                    messages += 1
            elif isinstance(r, Metadata):
                w.add_metadata(r.name, dict(r.metadata))
            elif isinstance(r, Attachment):
                w.add_attachment(create_time=r.create_time, log_time=r.log_time, name=r.name, media_type=r.media_type, data=r.data)
        w.add_metadata("veg.recovered", {"from": str(src), "messages": str(messages), "views": str(views), "stopped": stopped[0] if stopped else "complete"})
        w.finish()
    return Recovered(messages, len(chans), stopped[0] if stopped else "", views)
