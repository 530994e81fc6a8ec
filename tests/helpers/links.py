"""Zenoh transport settings that make a congestion test's link a known size, for tests that
stop a subscriber (SIGSTOP) and check what its publisher did meanwhile.

* :data:`SMALL_LINKS`: 64 KB socket buffers each way (the kernel doubles them; set, they do not
  grow, as loopback's do to MBs), beside Zenoh's two 64 KB send batches, and no shared-memory
  transport optimisation (with it, a frame of over 3 KB goes through a 16 MB shared-memory pool
  that a stopped subscriber holds on to: a 1 s pause of 96 KB frames lost 20 of 100): a stopped
  subscriber's link holds under 0.5 MB (3 of 100 such frames got through a pause, in a scratch
  run of two plain Zenoh sessions with these socket buffers), which a few 0.4 MB frames exceed.
* :data:`HOLDING`: a put blocked on a full link waits 120 s before Zenoh closes the link (not 5 s),
  so a publisher that waits for a stopped subscriber (the defect those tests look for) is held
  until the subscriber goes on, not let go by a closed link.
"""

from __future__ import annotations

import json
from pathlib import Path

SMALL_LINKS = {"transport": {"link": {"tcp": {"so_sndbuf": 65536, "so_rcvbuf": 65536}},
                             "shared_memory": {"transport_optimization": {"enabled": False}}}}
LINK_HOLDS_BYTES = 512 * 1024  # what a stopped subscriber's link holds with SMALL_LINKS, at most
HOLDING = {"transport": {"link": {"tx": {"queue": {"congestion_control": {"block": {"wait_before_close": 120_000_000}}}}}}}
HELD_S = 120.0  # that wait, in seconds: a test waits at most half of it for what must not be held


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def zenoh_config(path: Path, *parts: dict) -> str:
    """Write ``parts`` merged as one Zenoh config file at ``path``; returns its path."""
    merged: dict = {}
    for p in parts:
        merged = _merge(merged, p)
    path.write_text(json.dumps(merged))
    return str(path)
