"""The bus's exceptions, in a module of their own (no Zenoh): nodes and clients may catch them
without importing the bus. ``common.bus`` re-exports them."""

from __future__ import annotations

from common import keys


class BusError(RuntimeError):
    """The bus could not do what was asked (bad config, no reply, remote failure)."""


class BusOpenError(BusError):
    """The session could not be opened (no router in client mode, a bad Zenoh config): a setup
    error, reported in one line with exit status 2 by the ``veg`` commands."""


class RpcTimeout(BusError):
    """No reply in time: either no service answers the key (``absent``) or it is up but did not
    reply within the timeout (slow, stopped or cut off). ``service`` names it."""

    def __init__(self, key: str, service: str, timeout: float, absent: bool, detail: str = ""):
        self.key, self.service, self.timeout, self.absent = key, service, timeout, absent
        if absent:
            text = f"{service}: no service answers {key} within {timeout:g} s: is that service running? (`veg list`)"
        else:
            text = f"{service}: no reply from {key} within {timeout:g} s: the service is up but slow or stopped{detail}"
        super().__init__(text)


class Stopped(Exception):
    """The process was asked to stop (SIGINT/SIGTERM set the runtime's ``stop``) while it waited or
    worked: unwind and report "interrupted", never a failure."""


class RemoteError(BusError):
    """The remote procedure raised; ``kind`` is its exception type."""

    def __init__(self, key: str, kind: str, text: str):
        self.key, self.kind, self.text = key, kind, text
        super().__init__(f"{key}: {kind}: {text}")


def service_of(key: str) -> str:
    """``sim@robot`` for ``veg/robot/@rpc/sim/step``; the key itself when it is not an RPC key."""
    parts = key.split("/")
    if len(parts) == 5 and parts[0] == keys.ROOT and parts[2] == keys.RPC:
        return f"{parts[3]}@{parts[1]}"
    return key
