"""``GET /api/me/next`` sends a pair gzipped without compressing its sides at each request
(issue 30, item 7): the worker stores each side as a raw-deflate segment with its CRC-32 and
length (migration 0009, ``server.gzip_parts``), and the route joins them into one gzip stream,
deflating only the few hundred bytes of JSON between them. Before, Starlette's GZipMiddleware
compressed the whole ~0.45 MB at level 9 at every request, ~90 % of the route's time.

Over HTTP on the real app in process, on a real SQLite file brought up by the real migrations:
the bytes on the wire, decoded by Python's gzip module, by zlib as a gzip stream and by httpx as
a client decodes them, are byte for byte the plain answer, which is JSON-equal to what the route
sent before; nothing but that glue is compressed on the request path; a client that sends no
Accept-Encoding (or ``identity``) gets plain JSON; pairs stored in 0008's format or with no
payload are served as before, and the migration's way down gives 0008's format back."""
from __future__ import annotations

import gzip
import json
import os
import random
import zlib

import pytest
from sqlalchemy import create_engine, select

from server.gzip_parts import (GZIP_HEADER, accepts_gzip, crc32_combine, gzip_join, inflate, plain_join,
                               segment, stored_segment)
from server.migrate import downgrade, upgrade
from server.models import Query, Trajectory as TrajRow
from server.render import Renderer, side_json
from server.worker import Worker
from tests.server.conftest import ADMIN, bearer, vote_round
from tests.server.inproc import app_client
from tests.server.test_stored_payload import STUDY, _as_before, stored_json

GZIP = {"Accept-Encoding": "gzip, deflate, br"}  # as a browser asks


# ------------------------------------------------------------------ the stream itself

def test_crc32_combine_is_zlibs():
    rng = random.Random(1)
    for _ in range(300):
        a = os.urandom(rng.randint(0, 2000))
        b = os.urandom(rng.choice([0, 1, 2, 3, 7, 100, rng.randint(0, 70_000)]))
        assert crc32_combine(zlib.crc32(a), zlib.crc32(b), len(b)) == zlib.crc32(a + b)


@pytest.mark.parametrize("level", [1, 6, 9])
def test_joined_parts_are_one_standard_gzip_stream(level):
    rng = random.Random(level)
    text = json.dumps([[round(rng.uniform(-9, 9), 2) for _ in range(3)] for _ in range(20_000)]).encode()
    pieces = [b'{"head":1,"A":{"id":3,', segment(stored_segment(text[1:], level)), b'},"B":{"id":4,',
              segment(stored_segment(b"", level)), b"", segment(stored_segment(text[1:], level)), b"}"]
    plain = plain_join(pieces)
    assert plain == b'{"head":1,"A":{"id":3,' + text[1:] + b'},"B":{"id":4,' + text[1:] + b"}"
    joined = gzip_join(pieces)
    assert joined[:10] == GZIP_HEADER
    assert gzip.decompress(joined) == plain
    d = zlib.decompressobj(16 + zlib.MAX_WBITS)  # a gzip stream, as browsers and httpx read one
    assert d.decompress(joined) == plain and d.eof and d.unused_data == b""
    assert len(joined) < len(plain) / 2
    assert gzip.decompress(gzip_join([])) == b"" and gzip.decompress(gzip_join([b"x"])) == b"x"


def test_a_segment_that_does_not_match_its_crc_is_refused():
    seg = segment(stored_segment(b'"a":1}'))
    with pytest.raises(ValueError):
        inflate(seg._replace(crc=seg.crc ^ 1))
    assert segment(zlib.compress(b'{"a":1}', 6)) is None and segment(None) is None  # 0008's format


@pytest.mark.parametrize("value, gz", [
    (None, False), ("", False), ("identity", False), ("gzip", True), ("GZIP", True), ("gzip, deflate, br", True),
    ("br;q=1.0, gzip;q=0.8, *;q=0.1", True), ("gzip;q=0", False), ("gzip; q=0.0, identity", False),
    ("x-gzip", True), ("*", True), ("*;q=0", False), ("br, *;q=0", False), ("deflate, br", False),
    ("gzip;q=bad", False), ("gzip;q=0, *", False)])
def test_accept_encoding(value, gz):
    assert accepts_gzip(value) is gz


# ------------------------------------------------------------------ over HTTP

def _raw(client, tok: str, headers: dict) -> tuple[dict, bytes]:
    """The answer's headers and its bytes as they came, not decoded."""
    with client.stream("GET", "/api/me/next", headers={**bearer(tok), **headers}) as r:
        assert r.status_code == 200
        return dict(r.headers), b"".join(r.iter_raw())


def _without_accept_encoding(client, tok: str):
    req = client.build_request("GET", "/api/me/next", headers=bearer(tok))
    del req.headers["accept-encoding"]  # httpx adds one by default
    assert "accept-encoding" not in req.headers
    return client.send(req)


class _Compressed:
    """Counts the bytes given to any zlib compressor (the route's and the gzip middleware's)."""

    def __init__(self, monkeypatch):
        self.bytes = 0
        real = zlib.compressobj

        def compressobj(*a, **kw):
            c, counter = real(*a, **kw), self

            class Counted:
                def compress(self, data):
                    counter.bytes += len(data)
                    return c.compress(data)

                def flush(self, *f):
                    return c.flush(*f)
            return Counted()
        monkeypatch.setattr(zlib, "compressobj", compressobj)


def _open_two_rounds(client):
    """Two rounds of STUDY: ordinary pairs, repeats and attention checks."""
    created = client.post("/api/studies", json={**STUDY, "agents": 3, "steps": 40}, headers=bearer(ADMIN)).json()
    sid, toks = created["id"], [p["token"] for p in created["participants"]]
    worker = Worker(client.app.state.db, Renderer("scripted"))
    assert worker.run_one()
    client.post(f"/api/studies/{sid}/iterations", headers=bearer(ADMIN)).raise_for_status()
    for tok, pick in zip(toks, "AB"):
        vote_round(client, tok, lambda n, pick=pick: pick)
    assert worker.run_one()
    client.post(f"/api/studies/{sid}/iterations", headers=bearer(ADMIN)).raise_for_status()
    return sid, toks, worker


def test_a_pair_is_sent_gzipped_from_its_stored_sides_without_compressing_them(tmp_path, monkeypatch):
    with app_client(tmp_path) as client:
        db = client.app.state.db
        _, toks, _ = _open_two_rounds(client)
        with db.read_session() as r:
            assert {q.role for q in r.scalars(select(Query).where(Query.iteration == 2))} == {None, "repeat", "attention"}
            sizes = {t.id: segment(t.payload).size for t in r.scalars(select(TrajRow))}
        counted = _Compressed(monkeypatch)
        checked = 0
        for tok in toks:
            while (plain := client.get("/api/me/next", headers={**bearer(tok), "Accept-Encoding": "identity"})).json()["status"] == "pair":
                pair = plain.json()
                assert "content-encoding" not in plain.headers
                assert pair == _as_before(db, pair)
                assert '"w"' not in plain.text and "w" not in pair["A"] and "w" not in pair["B"]
                none = _without_accept_encoding(client, tok)
                assert "content-encoding" not in none.headers and none.content == plain.content

                counted.bytes = 0
                headers, raw = _raw(client, tok, GZIP)
                # Only the JSON between the sides was compressed, by the route: not the sides,
                # and nothing by the middleware (whose stream would carry zlib's own header).
                glue = len(plain.content) - sizes[pair["A"]["trajectory_id"]] - sizes[pair["B"]["trajectory_id"]]
                assert counted.bytes == glue < 400, (counted.bytes, glue)
                assert headers["content-encoding"] == "gzip" and raw[:10] == GZIP_HEADER
                assert headers["vary"] == "Accept-Encoding" and headers["etag"] == plain.headers["etag"]
                assert int(headers["content-length"]) == len(raw) < len(plain.content) / 3
                assert gzip.decompress(raw) == plain.content  # one layer of gzip, the plain bytes
                d = zlib.decompressobj(16 + zlib.MAX_WBITS)
                assert d.decompress(raw) == plain.content and d.eof and d.unused_data == b""
                decoded = client.get("/api/me/next", headers={**bearer(tok), **GZIP})  # as httpx decodes it
                assert decoded.headers["content-encoding"] == "gzip" and decoded.content == plain.content

                assert client.get("/api/me/next", headers={**bearer(tok), **GZIP, "If-None-Match": headers["etag"]}
                                  ).status_code == 304
                assert client.post("/api/me/votes", headers=bearer(tok), json={
                    "query_id": pair["query_id"], "choice": "A", "request_id": f"v{pair['query_id']}"}).status_code == 200
                checked += 1
        assert checked >= 6


def test_pairs_stored_in_0008s_format_or_without_payload_are_served_as_before(tmp_path):
    """Rendered at head, taken down to 0008 (whose format the way down gives back, as 0008's code
    reads it) and up again: those pairs, a pair with one side of each format and a pair with no
    payload are served the same bytes, gzipped by the middleware; round 2's repeats of them get
    gzip-ready payloads."""
    study = {**STUDY, "attention_rate": 0.0}
    with app_client(tmp_path) as client:
        created = client.post("/api/studies", json=study, headers=bearer(ADMIN)).json()
        sid, (ann, bob) = created["id"], [p["token"] for p in created["participants"]]
        assert Worker(client.app.state.db, Renderer("scripted")).run_one()
        client.post(f"/api/studies/{sid}/iterations", headers=bearer(ADMIN)).raise_for_status()
        before = {tok: client.get("/api/me/next", headers={**bearer(tok), "Accept-Encoding": "identity"}) for tok in (ann, bob)}
        url = client.app.state.settings.url
    downgrade(url, "0008")
    engine = create_engine(url)
    with engine.begin() as conn:
        rows = conn.execute(select(TrajRow.id, TrajRow.data, TrajRow.payload)).all()
        assert len(rows) == 8 and all(zlib.decompress(p) == side_json(d) for _, d, p in rows)  # 0008's reading
        a, b = (before[bob].json()[s]["trajectory_id"] for s in "AB")
        conn.execute(TrajRow.__table__.update().where(TrajRow.id == a).values(payload=None))  # bob: no payload for A
    engine.dispose()
    upgrade(url)
    with app_client(tmp_path) as client:
        db = client.app.state.db
        with db.session() as s:  # and one side in the new format: a pair of both kinds
            s.get(TrajRow, b).payload = stored_segment(side_json(s.get(TrajRow, b).data)[1:])
        for tok in (ann, bob):
            plain = client.get("/api/me/next", headers={**bearer(tok), "Accept-Encoding": "identity"})
            assert plain.content == before[tok].content and plain.json() == _as_before(db, plain.json())
            headers, raw = _raw(client, tok, GZIP)
            assert headers["content-encoding"] == "gzip" and raw[:10] != GZIP_HEADER  # the middleware's, as before
            assert gzip.decompress(raw) == plain.content
            assert _without_accept_encoding(client, tok).content == plain.content
        vote_round(client, ann, lambda n: "A")
        vote_round(client, bob, lambda n: "B")
        assert Worker(db, Renderer("scripted")).run_one()  # round 2, with a repeat of such a pair each
        with db.read_session() as r:
            assert {q.role for q in r.scalars(select(Query).where(Query.iteration == 2))} == {None, "repeat"}
            new = r.scalars(select(TrajRow).where(TrajRow.id > 8)).all()
            assert new and all(stored_json(t.payload) == side_json(t.data) for t in new)
        client.post(f"/api/studies/{sid}/iterations", headers=bearer(ADMIN)).raise_for_status()
        headers, raw = _raw(client, ann, GZIP)
        assert headers["content-encoding"] == "gzip" and raw[:10] == GZIP_HEADER
        plain = client.get("/api/me/next", headers={**bearer(ann), "Accept-Encoding": "identity"})
        assert gzip.decompress(raw) == plain.content and plain.json() == _as_before(db, plain.json())
