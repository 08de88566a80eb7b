"""A pair answered gzip-ready (issue 30: the worker's stored deflate segments stitched into one
gzip stream by ``server/gzip_parts.py``) decodes in a real Chromium to exactly the plain answer:
a lab's own web frontend built on ``GET /api/me/next`` gets the same pair as a client that takes
no gzip."""
from __future__ import annotations

import gzip
import json

import httpx
import pytest

from tests.e2e.conftest import E2E_OPTIMIZER, admin_headers
from tests.server.conftest import bearer, wait_for

pytestmark = pytest.mark.e2e

STUDY = {"name": "gzip-ready pairs (e2e)", "participants": ["ann", "ben"], "controller": "scripted",
         "agents": 4, "steps": 60, "iterations": 1, "pairs_per_participant": 1, "validation_per_participant": 1,
         "auto_advance": True, "optimizer": E2E_OPTIMIZER}


@pytest.fixture(scope="module")
def study(e2e_server):
    r = httpx.post(e2e_server.url + "/api/studies", json=STUDY, headers=admin_headers(), timeout=30)
    assert r.status_code == 201, r.text
    created = r.json()
    wait_for(e2e_server.url, created["id"], lambda s: s["state"] == "collecting", timeout=180)
    return created


def test_chromium_decodes_the_stitched_gzip_pair_to_the_plain_answer(e2e_server, study, browser):
    token = study["participants"][0]["token"]
    url = e2e_server.url + "/api/me/next"
    # What goes on the wire to a gzip client is the stitched stream, not the middleware's.
    with httpx.Client(timeout=30) as http:
        with http.stream("GET", url, headers={**bearer(token), "Accept-Encoding": "gzip"}) as r:
            raw = b"".join(r.iter_raw())
            assert r.status_code == 200 and r.headers["content-encoding"] == "gzip"
            assert r.headers["vary"] == "Accept-Encoding"
        assert raw[:2] == b"\x1f\x8b"
        plain = http.get(url, headers={**bearer(token), "Accept-Encoding": "identity"})
        assert "content-encoding" not in plain.headers
    expected = plain.json()
    assert expected["status"] == "pair" and "w" not in expected["A"] and "w" not in expected["B"]

    ctx = browser.new_context()
    page = ctx.new_page()
    page.goto(e2e_server.url + "/api/health")  # same origin, so the fetch below reads every header
    got = page.evaluate("""async ([url, token]) => {
        const r = await fetch(url, {headers: {Authorization: 'Bearer ' + token}});
        return {status: r.status, encoding: r.headers.get('content-encoding'), body: await r.text()};
    }""", [url, token])
    ctx.close()
    assert got["status"] == 200
    assert got["encoding"] == "gzip"  # Chromium asked for it and decoded it itself
    assert json.loads(got["body"]) == expected
    assert got["body"].encode() == plain.content  # byte for byte, not only the same JSON
    # Chromium does not check the gzip trailer (a wrong CRC-32 still decodes there); a strict
    # decoder does, and other clients may be strict.
    assert gzip.decompress(raw) == plain.content
