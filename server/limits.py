"""Bounds on what one request may cost before anything checks it: the size of its body."""
from __future__ import annotations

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
