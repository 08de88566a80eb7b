"""Connections that send no whole request are closed, and their number is capped (issue 30,
item 4): before, 200 idle sockets and 200 that trickled headers stayed open for good, and 1100
used up the open files (/api/health failed).

The real ``prefnav serve`` (which starts uvicorn with ``server.limits.uvicorn_options``), real
sockets to 127.0.0.1, every loop bounded."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.server import rawhttp as raw
from tests.server.conftest import ServerProcess

TIMEOUT_S, KEEP_ALIVE_S, CAP = 1.0, 1, 30
HEALTH = raw.head("GET", "/api/health", 0, {}).replace(b"Host: 127.0.0.1:0", b"Host: x")


class GuardedServer(ServerProcess):
    def argv(self) -> list[str]:
        return [str(Path(sys.executable).with_name("prefnav")), "serve", "--host", "127.0.0.1", "--port", str(self.port)]


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    s = GuardedServer(tmp_path_factory.mktemp("conns"), {
        "PREFNAV_RUN_WORKER": "false", "PREFNAV_VISER_ENABLED": "false", "PREFNAV_REQUEST_TIMEOUT_S": str(TIMEOUT_S),
        "PREFNAV_KEEP_ALIVE_S": str(KEEP_ALIVE_S), "PREFNAV_MAX_CONNECTIONS": str(CAP),
        "PREFNAV_MAX_HEADER_BYTES": "8192"}).start()
    yield s
    s.stop()


def _all_closed(socks, within: float) -> list[float | None]:
    deadline = time.monotonic() + within
    return [raw.closed_within(s, max(0.1, deadline - time.monotonic())) for s in socks]


def test_connections_that_send_nothing_are_closed(srv):
    socks = [raw.connect(srv.port) for _ in range(20)]
    try:
        closed = _all_closed(socks, TIMEOUT_S + 3)
        assert all(t is not None for t in closed), closed
    finally:
        for s in socks:
            s.close()
    assert httpx.get(srv.url + "/api/health").status_code == 200


def test_connections_that_trickle_their_headers_are_closed(srv):
    socks = [raw.connect(srv.port) for _ in range(10)]
    try:
        for s in socks:
            s.sendall(b"GET /api/health HTTP/1.1\r\nHost: x\r\n")
        t0 = time.monotonic()
        open_ = list(socks)
        while open_ and time.monotonic() - t0 < TIMEOUT_S + 3:  # one header line each per 0.2 s, never the end
            open_ = [s for s in open_ if raw.send_quietly(s, b"X-Slow: 1\r\n")]
            time.sleep(0.2)
        assert not open_, f"{len(open_)} of 10 still open after {time.monotonic() - t0:.1f} s"
        assert time.monotonic() - t0 >= TIMEOUT_S * 0.5  # a legitimate client has its time
    finally:
        for s in socks:
            s.close()


def test_a_body_that_never_ends_is_closed(srv):
    with raw.connect(srv.port) as s:
        s.sendall(raw.head("POST", "/api/studies", srv.port, {"Content-Length": "100", "Content-Type": "application/json",
                                                              "Authorization": "Bearer x"}) + b"{")
        status, _ = raw.read_answer(s)  # the token is checked first
        assert status == 403
        t0 = time.monotonic()
        while time.monotonic() - t0 < TIMEOUT_S + 3 and raw.send_quietly(s, b" "):
            time.sleep(0.2)
        assert time.monotonic() - t0 < TIMEOUT_S + 3, "the body trickled on"


def test_a_slow_but_whole_request_is_answered_and_keep_alive_ends(srv):
    with raw.connect(srv.port) as s:
        s.sendall(HEALTH[:10])
        time.sleep(TIMEOUT_S * 0.4)
        s.sendall(HEALTH[10:])
        assert raw.read_answer(s)[0] == 200
        s.sendall(HEALTH)  # the connection is kept for the next request
        assert raw.read_answer(s)[0] == 200
        took = raw.closed_within(s, KEEP_ALIVE_S + 3)
        assert took is not None and took >= KEEP_ALIVE_S * 0.5, took


def test_a_head_too_large_is_431(srv):
    with raw.connect(srv.port) as s:
        s.sendall(b"GET /api/health HTTP/1.1\r\nHost: x\r\n")
        for _ in range(20):  # 20 kB of headers, over the 8 kB
            if not raw.send_quietly(s, b"X-Big: " + b"y" * 1000 + b"\r\n"):
                break
        status, answer = raw.read_answer(s)
        assert status == 431
        # the error body of every refusal (server.schemas.ErrorOut)
        assert answer.endswith(b'{"detail": "request head is over the limit of 8192 bytes (PREFNAV_MAX_HEADER_BYTES)"}'), answer


def test_connections_beyond_the_cap_are_refused_at_once(srv):
    socks = [raw.connect(srv.port) for _ in range(CAP + 10)]
    try:
        time.sleep(0.3)  # well within the request timeout: the first CAP are still open, idle
        with raw.connect(srv.port) as extra:
            status, answer = raw.read_answer(extra)
            assert status == 503 and b"Content-Type: application/json" in answer, answer
            assert answer.endswith(b'{"detail": "too many connections (PREFNAV_MAX_CONNECTIONS); retry later"}'), answer
        refused = 0
        for s in socks:
            s.settimeout(0.05)
            try:
                refused += s.recv(100).startswith(b"HTTP/1.1 503")
            except TimeoutError:
                pass
        assert refused == 10, refused
        _all_closed(socks, TIMEOUT_S + 3)  # the idle ones go, and the port serves again
        assert httpx.get(srv.url + "/api/health").status_code == 200
    finally:
        for s in socks:
            s.close()
