"""Remote procedures over Zenoh queryables: :class:`Served` and the bus's ``serve``/``call``.

Every call carries a request id (the query's attachment); a procedure served with ``once=True``
(step, reset: anything that changes state) runs at most once per id and answers a repeat with its
first reply. Errors come back as :class:`~common.errors.RemoteError` (the remote exception's
type and text), or as the declared error class of a :class:`~common.procedures.Procedure`
called with :meth:`RpcMixin.call_procedure`. :class:`RpcMixin` is part of
:class:`common.bus.Bus`.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from common.codec import DecodeError, M, Message, decode, encode
from common.errors import RemoteError, RpcTimeout, service_of
from common.messages import RpcError
from common.procedures import Procedure
from common.workers import LogThrottle, Worker

log = logging.getLogger("veg.bus")

ONCE_MEMORY = 256  # replies a once-only procedure keeps to answer repeated requests


class Served:
    """A procedure served over a queryable; handled on a thread of ours, one call at a time.

    With ``once`` (procedures that change state: step, reset) a request runs at most once: its id
    (the query's attachment, set by :meth:`Bus.call`) and reply are kept, and a repeat of the
    id (a query Zenoh or the caller sent again after the link was lost) gets the first reply.
    """

    def __init__(self, session: zenoh.Session, key: str, req_cls: type[Message], handler: Callable[[Any], Message], once: bool = False):
        self.key, self.calls, self.errors, self.repeats = key, 0, 0, 0
        self.once = once
        self._req_cls, self._handler = req_cls, handler
        self._done: collections.OrderedDict[bytes, tuple[bool, bytes, str]] = collections.OrderedDict()
        self._throttle = LogThrottle(log)
        self._worker = Worker(f"rpc:{key}", self._answer)
        self._queryable = session.declare_queryable(key, self._worker.offer)

    def _answer(self, query: zenoh.Query) -> None:
        try:
            rid = query.attachment.to_bytes() if self.once and query.attachment is not None else None
            if rid is not None and rid in self._done:
                self.repeats += 1
                self._throttle("repeat", logging.INFO, "%s: request %s came again: answered with its first reply, not run again", self.key, rid.decode(errors="replace"))
                result = self._done[rid]
            else:
                result = self._run(query)
                if rid is not None:
                    self._done[rid] = result
                    while len(self._done) > ONCE_MEMORY:
                        self._done.popitem(last=False)
            ok, payload, encoding = result
            try:
                if ok:
                    query.reply(self.key, payload, encoding=zenoh.Encoding(encoding))
                else:
                    query.reply_err(payload, encoding=zenoh.Encoding(encoding))
            except Exception as e:  # noqa: BLE001 - the caller is gone (its link was lost): it may ask again
                self._throttle("reply", logging.WARNING, "%s: could not send the reply: %s", self.key, e)
        finally:
            query.drop()

    def _run(self, query: zenoh.Query) -> tuple[bool, bytes, str]:
        self.calls += 1
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            request = decode(payload, self._req_cls, key=self.key)
            reply = self._handler(request)
            return True, encode(reply), reply.encoding()
        except Exception as e:  # noqa: BLE001 - every failure goes back to the caller
            self.errors += 1
            if not isinstance(e, (ValueError, LookupError)):  # bad requests are the caller's to report
                self._throttle(type(e).__name__, logging.ERROR, "procedure %s failed: %s: %s", self.key, type(e).__name__, e, exc_info=True)
            return False, encode(RpcError(kind=type(e).__name__, text=str(e))), RpcError.encoding()

    def close(self) -> None:
        try:
            self._queryable.undeclare()
        except Exception:  # noqa: BLE001 - already gone with its session
            pass
        self._worker.close()


def _decode_reply(payload: bytes, reply_cls: type[M] | tuple[type[Message], ...], key: str) -> M:
    if not isinstance(reply_cls, tuple):
        return decode(payload, reply_cls, key=key)
    msg = decode(payload, None, key=key)
    if not isinstance(msg, reply_cls):
        raise DecodeError(f"reply is {type(msg).__name__}, expected {' or '.join(c.__name__ for c in reply_cls)}", key=key, schema=msg.SCHEMA)
    return msg  # type: ignore[return-value]


class RpcMixin:
    """The procedure half of :class:`common.bus.Bus` (its ``_s`` session, ``_owned`` and ``_queriers``)."""

    _s: zenoh.Session
    _owned: list[Any]
    _queriers: dict[str, Any]
    _client_id: str
    _calls: int
    _calls_lock: threading.Lock

    def serve(self, key: str, req_cls: type[Message], handler: Callable[[Any], Message], *, once: bool = False) -> Served:
        """Serve a procedure; ``once`` for those that change state (run at most once per request)."""
        served = Served(self._s, key, req_cls, handler, once=once)
        self._owned.append(served)
        return served

    def call(self, key: str, request: Message, reply_cls: type[M] | tuple[type[Message], ...], *, timeout: float = 10.0) -> M:
        """Call the procedure at ``key``; raises :class:`RpcTimeout` (absent or slow service, named)
        or :class:`RemoteError` (the procedure raised).

        The call first waits (until ``timeout``) for a service to appear, then sends the request
        once, with a request id. Only if the query ends with no reply at all (the link to the
        service was lost: it was stopped for longer than Zenoh's lease, say) is the same request
        id asked again once the service is back; a ``once`` procedure answers that from memory.
        """
        payload, encoding = encode(request), zenoh.Encoding(request.encoding())
        with self._calls_lock:
            self._calls += 1
            rid = f"{self._client_id}-{self._calls}".encode()
        service, deadline = service_of(key), time.monotonic() + timeout
        sent = False
        while True:
            if not self._wait_for_service(key, deadline):
                lost = " (the link to it was lost during the call)" if sent else ""
                raise RpcTimeout(key, service, timeout, absent=not sent, detail=lost)
            left = max(deadline - time.monotonic(), 0.01)
            replies = self._s.get(key, payload=payload, encoding=encoding, attachment=rid, timeout=left, target=zenoh.QueryTarget.BEST_MATCHING)
            sent = True
            for reply in replies:
                if reply.ok is not None:
                    return _decode_reply(reply.ok.payload.to_bytes(), reply_cls, key)
                err = reply.err
                if str(err.encoding) != RpcError.encoding():  # Zenoh's own error: "Timeout"
                    text = err.payload.to_string()
                    if text.strip().lower() == "timeout":
                        raise RpcTimeout(key, service, timeout, absent=False)
                    raise RemoteError(key, "ZenohError", text)
                try:
                    e = decode(err.payload.to_bytes(), RpcError, key=key)
                except DecodeError:
                    raise RemoteError(key, "Error", err.payload.to_string()) from None
                raise RemoteError(key, e.kind, e.text)
            if time.monotonic() + 0.05 >= deadline:
                raise RpcTimeout(key, service, timeout, absent=False, detail=" (the query ended with no reply)")
            time.sleep(0.05)

    def get_raw(self, key: str, payload: bytes, encoding: str, *, timeout: float = 2.0) -> list[tuple[bool, bytes]]:
        """One query of ``payload`` as it is (no request id, no decoding): ``(ok, payload)`` per reply.
        For tools that send what a client never would (``bench/fuzz.py``); clients use :meth:`call`."""
        replies = self._s.get(key, payload=payload, encoding=zenoh.Encoding(encoding), timeout=timeout,
                              target=zenoh.QueryTarget.BEST_MATCHING)
        return [(r.ok is not None, (r.ok.payload if r.ok is not None else r.err.payload).to_bytes()) for r in replies]

    def _wait_for_service(self, key: str, deadline: float) -> bool:
        """Whether a queryable for ``key`` is known (waiting for one until ``deadline``)."""
        querier = self._queriers.get(key)
        if querier is None:
            querier = self._queriers[key] = self._s.declare_querier(key, target=zenoh.QueryTarget.BEST_MATCHING)
            self._owned.append(querier)
        while True:
            status = querier.matching_status
            if bool(getattr(status, "matching", status)):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)

    # -- declared procedures (common.procedures) ------------------------------

    def serve_procedure(self, rig: str, proc: Procedure, handler: Callable[[Any], Message]) -> Served:
        """Serve ``proc`` on ``rig`` with its declared request type and once-only flag; a handler that
        returns anything but the declared reply type fails the call (TypeError)."""

        def checked(request: Any) -> Message:
            reply = handler(request)
            proc.check_reply(reply)
            return reply

        return self.serve(proc.key(rig), proc.request, checked, once=proc.once)

    def call_procedure(self, rig: str, proc: Procedure, request: Message, *, timeout: float = 10.0) -> Any:
        """Call ``proc`` on ``rig``; a declared error comes back as its class (see :meth:`Procedure.remote`)."""
        proc.check_request(request)
        try:
            return self.call(proc.key(rig), request, proc.reply, timeout=timeout)
        except RemoteError as e:
            raise proc.remote(e) from None
