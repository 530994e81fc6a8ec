"""A veg payload's header fields, read without decoding the message (the recorder's
publish times and gap counts, the perception replicas' frame split)."""

from __future__ import annotations

import io

import msgpack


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
