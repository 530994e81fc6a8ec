"""A received sample before decoding (what the recorder stores): no Zenoh here."""

from __future__ import annotations

from dataclasses import dataclass

@dataclass
class RawSample:
    """A received sample before decoding: what the recorder stores."""

    key: str
    payload: bytes
    encoding: str
    recv_ns: int
