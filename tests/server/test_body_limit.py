"""A body over PREFNAV_MAX_BODY_BYTES is refused 413 before it is read, and a body is read only
for a caller whose token holds (issue 30, item 3). Before, a 48 MB POST /api/studies without
a token was read whole (2.5-5.3 s, +284 MB) and then answered 401.

A real uvicorn, real sockets on 127.0.0.1: a refusal "before reading" is an answer that comes
while the client has not sent the body (it never does here)."""
from __future__ import annotations

import time

import httpx
import pytest

from tests.server import rawhttp as raw
from tests.server.conftest import ADMIN, ServerProcess

LIMIT = 65_536
BIG = 48_000_000
JSON = {"Content-Type": "application/json"}
ADMIN_H = {"Authorization": f"Bearer {ADMIN}"}


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    s = ServerProcess(tmp_path_factory.mktemp("limit"), {
        "PREFNAV_RUN_WORKER": "false", "PREFNAV_VISER_ENABLED": "false", "PREFNAV_MAX_BODY_BYTES": str(LIMIT)}).start()
    r = httpx.post(s.url + "/api/studies", json={"name": "s", "participants": ["ann", "bob"]}, headers=ADMIN_H)
    s.participant = r.json()["participants"][0]["token"]
    yield s
    s.stop()


@pytest.mark.parametrize("auth", [{}, ADMIN_H], ids=["no token", "admin"])
def test_a_declared_length_over_the_limit_is_413_before_the_body(srv, auth):
    with raw.connect(srv.port) as s:
        t0 = time.monotonic()
        s.sendall(raw.head("POST", "/api/studies", srv.port, {**JSON, **auth, "Content-Length": str(BIG)}))
        status, answer = raw.read_answer(s)  # the body is never sent: an answer means it was not awaited
        assert status == 413, answer
        assert f"request body of {BIG} bytes is over the limit of {LIMIT} bytes".encode() in answer, answer
        assert time.monotonic() - t0 < 3
        assert raw.closed_within(s, 3) is not None  # and the connection is not kept to drain it


def test_a_chunked_body_over_the_limit_is_413_at_the_limit(srv):
    with raw.connect(srv.port) as s:
        s.sendall(raw.head("POST", "/api/studies", srv.port, {**JSON, **ADMIN_H, "Transfer-Encoding": "chunked"}))
        sent = 0
        while sent <= 4 * LIMIT and raw.send_quietly(s, raw.chunk(b" " * 4096)):
            sent += 4096
        # The last chunk is never sent: a 413 now came at the limit, not at the body's end.
        status, answer = raw.read_answer(s)
        assert status == 413, answer
        assert b"limit of 65536 bytes" in answer


@pytest.mark.parametrize(("path", "auth", "code"), [
    ("/api/studies", {}, 401), ("/api/studies", {"Authorization": "Bearer wrong"}, 403),
    ("/api/me/votes", {}, 401), ("/api/me/votes", {"Authorization": "Bearer wrong"}, 403),
])
def test_the_token_is_checked_before_the_body_is_read(srv, path, auth, code):
    for framing in ({"Transfer-Encoding": "chunked"}, {"Content-Length": str(LIMIT - 10)}):
        with raw.connect(srv.port) as s:
            s.sendall(raw.head("POST", path, srv.port, {**JSON, **auth, **framing}))
            s.sendall(raw.chunk(b"{") if "Transfer-Encoding" in framing else b"{")  # and no more
            status, answer = raw.read_answer(s)
            assert status == code, (framing, answer)


def test_bodies_under_the_limit_are_taken(srv):
    r = httpx.post(srv.url + "/api/studies", json={"name": "n" * 200, "participants": [f"p{i:03d}" + "x" * 96
                                                                                       for i in range(100)]},
                   headers=ADMIN_H)
    assert r.status_code == 201, r.text
    assert len(r.request.content) < LIMIT
    r = httpx.post(srv.url + "/api/me/votes", json={"query_id": 1, "choice": "A", "request_id": "r"},
                   headers={"Authorization": f"Bearer {srv.participant}"})
    assert r.status_code == 404 and "no query 1" in r.text, r.text  # read and judged: no worker, no queries
    assert httpx.get(srv.url + "/api/health").status_code == 200
