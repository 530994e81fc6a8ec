"""A Foxglove WebSocket client's first step: connect (retrying while the server comes up)."""

from __future__ import annotations

import asyncio
import time


async def connect(port: int, timeout: float = 30.0):
    import websockets

    deadline = time.monotonic() + timeout
    while True:
        try:
            return await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=5, max_size=None)
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)
