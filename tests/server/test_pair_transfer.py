"""A pair costs its bytes once (issue 33, item 5): gzipped, poses to the centimetre, and a client
that holds the pair (If-None-Match: its ETag) gets 304 without it. Before, every
GET /api/me/next until the vote sent the whole ~486 KB again, uncompressed."""
from __future__ import annotations

import re

from server.render import Renderer
from server.worker import Worker
from tests.server.conftest import ADMIN, bearer
from tests.server.inproc import app_client

STUDY = {"name": "bytes", "participants": ["ann", "bob"], "agents": 3, "steps": 60, "iterations": 1,
         "pairs_per_participant": 2, "controller": "scripted", "optimizer": {"n_update": 20, "n_sample": 50, "n_forward": 4}}


def test_a_pair_is_gzipped_compact_and_not_sent_again(tmp_path):
    with app_client(tmp_path) as client:
        created = client.post("/api/studies", json=STUDY, headers=bearer(ADMIN)).json()
        assert Worker(client.app.state.db, Renderer("scripted")).run_one()
        assert client.post(f"/api/studies/{created['id']}/iterations", headers=bearer(ADMIN)).status_code == 200
        me = {**bearer(created["participants"][0]["token"]), "Accept-Encoding": "gzip"}

        r = client.get("/api/me/next", headers=me)
        assert r.status_code == 200 and r.headers["content-encoding"] == "gzip"
        assert r.num_bytes_downloaded < len(r.content) / 3, (r.num_bytes_downloaded, len(r.content))
        etag, pair = r.headers["etag"], r.json()
        assert "etag" not in pair and "private" in r.headers["cache-control"]
        numbers = re.findall(r"-?\d+\.(\d+)", r.text[r.text.index('"poses"'):r.text.index('"stop"')])
        assert numbers and max(map(len, numbers)) <= 2

        again = client.get("/api/me/next", headers={**me, "If-None-Match": etag})
        assert again.status_code == 304 and again.content == b"" and again.headers["etag"] == etag
        # Weak: the gzip and identity bodies share it. Matched weakly, with or without the W/.
        assert etag.startswith('W/"pair-v1-'), etag
        assert client.get("/api/me/next", headers={**me, "If-None-Match": f'{etag}, "other"'}).status_code == 304
        assert client.get("/api/me/next", headers={**me, "If-None-Match": etag.removeprefix("W/")}).status_code == 304
        assert client.get("/api/me/next", headers={**me, "If-None-Match": '"pair-v1-0-0-0"'}).status_code == 200

        vote = {"query_id": pair["query_id"], "choice": "A", "request_id": "one"}
        assert client.post("/api/me/votes", json=vote, headers=me).status_code == 200
        nxt = client.get("/api/me/next", headers={**me, "If-None-Match": etag})  # the old pair's tag
        assert nxt.status_code == 200 and nxt.json()["query_id"] != pair["query_id"]
        assert nxt.headers["etag"] != etag
        # Waiting and done answers carry no tag: a held tag gets the status, not a 304.
        vote = {"query_id": nxt.json()["query_id"], "choice": "B", "request_id": "two"}
        assert client.post("/api/me/votes", json=vote, headers=me).status_code == 200
        wait = client.get("/api/me/next", headers={**me, "If-None-Match": nxt.headers["etag"]})
        assert wait.status_code == 200 and wait.json()["status"] == "waiting" and "etag" not in wait.headers
