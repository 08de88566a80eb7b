"""``Server-Timing`` on every answer: ``app;dur=<ms>``, the time from the request reaching the app
to its answer starting, so that a client (``benchmarks/server_load.py``) can tell the server's
share of a latency from the wait in front of it (the connection, the client's own threads).

A route may add metrics of its own to the list under :data:`SCOPE_KEY` in the request's scope, as
``(name, ms or None, desc or None)`` (a vote says how long it waited for the vote writer, for the
write lock, for its batch's SQL and for the commit: :mod:`server.vote_batch`); they follow
``app`` in the same header."""
from __future__ import annotations

import time

from starlette.types import ASGIApp, Message, Receive, Scope, Send

#: Where a request's own metrics wait for the answer: a list in the ASGI scope, which every
#: middleware and the route share.
SCOPE_KEY = "prefnav.server_timing"


def _metric(name: str, ms: float | None, desc: str | None) -> str:
    return name + ("" if desc is None else f';desc="{desc}"') + ("" if ms is None else f";dur={ms:.1f}")


class ServerTiming:
    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        metrics: list[tuple[str, float | None, str | None]] = []
        scope[SCOPE_KEY] = metrics

        async def timed(message: Message) -> None:
            if message["type"] == "http.response.start":
                ms = (time.perf_counter() - t0) * 1000
                value = ", ".join(_metric(*m) for m in [("app", ms, None), *metrics])
                message = {**message, "headers": [*message.get("headers", []), (b"server-timing", value.encode())]}
            await send(message)

        await self.app(scope, receive, timed)
