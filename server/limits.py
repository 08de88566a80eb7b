"""Bounds on what one request may cost before anything checks it: the size of its body."""
from __future__ import annotations

import json

from starlette.exceptions import HTTPException
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send


def too_large(limit: int, size: int | None = None) -> str:
    got = f"of {size} bytes " if size is not None else ""
    return f"request body {got}is over the limit of {limit} bytes (PREFNAV_MAX_BODY_BYTES)"


class BodyLimit:
    """413 for a body over ``limit`` bytes. A declared Content-Length over it is answered
    before a byte of the body is read; a chunked (or under-declared) body is counted as it
    arrives and refused at the chunk that crosses the limit, so no more than ``limit`` bytes
    (plus one chunk) are ever held. Before, a 48 MB body was read whole, then refused 401."""

    def __init__(self, app: ASGIApp, limit: int):
        self.app, self.limit = app, limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = None
        for name, value in scope["headers"]:
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = None  # the server (h11, httptools) refuses such a request itself
                break
        if declared is not None and declared > self.limit:
            # Connection: close, so that the server does not wait to read what it will not use.
            await JSONResponse({"detail": too_large(self.limit, declared)}, status_code=413,
                               headers={"Connection": "close"})(scope, receive, send)
            return
        received = 0

        async def counted() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    # Raised inside the app's own read: its exception handlers answer it, and
                    # FastAPI lets an HTTPException from reading the body through as it is.
                    raise HTTPException(413, too_large(self.limit), headers={"Connection": "close"})
            return message

        await self.app(scope, counted, send)


# ---------------------------------------------------------------- connections

def raw_answer(status: str, detail: str, *headers: str) -> bytes:
    """A whole HTTP answer, written by the protocol itself before any app sees the request, with
    the error body of every other refusal (``{"detail": ...}``, :class:`server.schemas.ErrorOut`)."""
    body = json.dumps({"detail": detail}).encode()
    head = [f"HTTP/1.1 {status}", "Connection: close", "Content-Type: application/json",
            f"Content-Length: {len(body)}", *headers]
    return "\r\n".join(head).encode() + b"\r\n\r\n" + body


#: Written to a connection over the cap, which is then closed: it costs one file descriptor
#: for no longer than this takes.
_BUSY = raw_answer("503 Service Unavailable", "too many connections (PREFNAV_MAX_CONNECTIONS); retry later",
                   "Retry-After: 5")


class _Guarded:
    """Mixed into uvicorn's HTTP protocol: uvicorn closes a connection only when it is idle
    *after* a response (``timeout_keep_alive``); one that never sends a request, or trickles
    its headers, was kept forever, and 1100 of them used up the server's file descriptors.

    - a request (head and body) must arrive whole within ``request_timeout_s`` of its first
      byte (of the connection's start, for the first request), or the connection is closed;
    - a request head over ``max_header_bytes`` is answered 431 and closed (httptools, unlike
      h11, has no bound of its own);
    - beyond ``max_connections`` open connections a new one is answered 503 and closed.
    """

    request_timeout_s: float = 5.0
    max_header_bytes: int = 16_384
    max_connections: int = 512

    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        self._guard = None
        self._head_bytes = 0
        if len(self.connections) > self.max_connections:
            transport.write(_BUSY)
            transport.close()
            return
        self._arm()

    def data_received(self, data: bytes) -> None:
        if self._waiting_for_head():
            end = data.find(b"\r\n\r\n")
            self._head_bytes += len(data) if end < 0 else end
            if self._head_bytes > self.max_header_bytes:
                self._cancel()
                self.transport.write(raw_answer(
                    "431 Request Header Fields Too Large",
                    f"request head is over the limit of {self.max_header_bytes} bytes (PREFNAV_MAX_HEADER_BYTES)"))
                self.transport.close()
                return
            self._arm()  # only if not armed: the time runs from the request's first byte
        super().data_received(data)
        if self._waiting_for_client():
            self._arm()
        else:
            self._cancel()
            self._head_bytes = 0

    def connection_lost(self, exc) -> None:
        self._cancel()
        super().connection_lost(exc)

    def handle_websocket_upgrade(self) -> None:
        self._cancel()  # the websocket protocol takes the transport over
        super().handle_websocket_upgrade()

    def _waiting_for_head(self) -> bool:
        return self.cycle is None or self.cycle.response_complete

    def _waiting_for_client(self) -> bool:
        """A request is still being sent: its head, or (answered or not) its body."""
        return self._waiting_for_head() or self.cycle.more_body

    def _arm(self) -> None:
        if getattr(self, "_guard", None) is None:
            self._guard = self.loop.call_later(self.request_timeout_s, self._expired)

    def _cancel(self) -> None:
        if getattr(self, "_guard", None) is not None:
            self._guard.cancel()
            self._guard = None

    def _expired(self) -> None:
        self._guard = None
        if self.transport.is_closing():
            return
        if self.cycle is not None and not self.cycle.response_complete and not self.cycle.more_body:
            return  # the request is whole and the app is answering it: not the client's time
        self.transport.close()


def guarded_protocol(settings):
    """uvicorn's HTTP protocol (httptools when installed, as uvicorn's "auto" picks) with the
    bounds of ``settings``."""
    try:
        from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol as Base
    except ImportError:
        from uvicorn.protocols.http.h11_impl import H11Protocol as Base
    return type("GuardedHTTP", (_Guarded, Base), {
        "request_timeout_s": settings.request_timeout_s, "max_header_bytes": settings.max_header_bytes,
        "max_connections": settings.max_connections})


def uvicorn_options(settings) -> dict:
    """What ``uvicorn.run`` needs, beside host and port, to bound what idle or slow clients hold."""
    return {
        "http": guarded_protocol(settings),
        "timeout_keep_alive": settings.keep_alive_s,
        "h11_max_incomplete_event_size": settings.max_header_bytes,
        # uvicorn's own cap counts requests in flight too; ours, one above it, refuses the
        # connection itself (before, uvicorn accepted every connection and answered 503 later).
        "limit_concurrency": settings.max_connections + 1,
    }
