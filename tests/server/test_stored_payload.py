"""Each pair's participant payload is stored when the worker renders it (migration 0008), so that
``GET /api/me/next`` sends stored bytes instead of decoding the two trajectories at each request;
since 0009 stored gzip-ready, so that the route sends them gzipped without compressing them
(test_gzip_ready_payload.py checks the gzip stream itself).

Over HTTP on the real app in process, on a real SQLite file brought up by the real migrations:
the stored answer is byte for byte the one built from the trajectories (the way of pairs rendered
before the migration, which keep no payload and must still be served), and JSON-equal to what
the route sent before: its dict, validated and encoded by FastAPI as a ``NextOut``."""
from __future__ import annotations

import numpy as np
from sqlalchemy import select

from server.migrate import downgrade
from server.models import Query, Trajectory as TrajRow
from server.gzip_parts import inflate, segment
from server.render import Renderer, participant_view, side_json
from server.schemas import NextOut
from server.services import sides
from server.worker import Worker
from sim.trajectory import Trajectory
from tests.server.conftest import ADMIN, bearer, vote_round
from tests.server.inproc import app_client

#: Two rounds with repeats and attention checks: every kind of stored pair.
STUDY = {"name": "stored", "participants": ["ann", "bob"], "agents": 2, "steps": 12, "iterations": 2,
         "pairs_per_participant": 2, "validation_per_participant": 0, "controller": "scripted",
         "repeat_share": 0.5, "attention_rate": 0.5, "optimizer": {"n_update": 20, "n_sample": 50, "n_forward": 4}}
PLAIN = {"Accept-Encoding": "identity"}


def stored_json(payload: bytes) -> bytes:
    """A side's JSON from its stored payload (gzip-ready: the JSON after its opening brace)."""
    return b"{" + inflate(segment(payload))


def _as_before(db, pair: dict) -> dict:
    """The pair as the route built it before: each side decoded from its trajectory's file
    (poses to 2 decimals), the dict validated and encoded by FastAPI as a NextOut."""
    with db.read_session() as r:
        q = r.get(Query, pair["query_id"])
        built = {}
        for name, tid in zip("AB", sides(q)):
            view = participant_view(Trajectory.from_bytes(r.get(TrajRow, tid).data))
            view["poses"] = np.round(np.asarray(view["poses"], dtype=float), 2).tolist()
            built[name] = {"trajectory_id": tid, **view}
    head = {k: pair[k] for k in ("status", "query_id", "kind", "iteration", "pair_number", "pairs_this_round",
                                 "watch_to_vote", "allow_equal")}
    return NextOut(**head, **built).model_dump(mode="json")


def _start(client, sid: int) -> None:
    client.post(f"/api/studies/{sid}/iterations", headers=bearer(ADMIN)).raise_for_status()


def test_the_stored_payload_is_the_built_one_and_every_rendered_side_has_it(tmp_path):
    with app_client(tmp_path) as client:
        db = client.app.state.db
        created = client.post("/api/studies", json=STUDY, headers=bearer(ADMIN)).json()
        sid, (ann, bob) = created["id"], (p["token"] for p in created["participants"])
        worker = Worker(db, Renderer("scripted"))
        assert worker.run_one()
        _start(client, sid)
        vote_round(client, ann, lambda n: "A")
        vote_round(client, bob, lambda n: "B")
        assert worker.run_one()  # round 2: its pairs, a repeat each and attention checks
        _start(client, sid)
        with db.read_session() as r:
            rows = r.scalars(select(TrajRow).order_by(TrajRow.id)).all()
            roles = {q.role for q in r.scalars(select(Query).where(Query.iteration == 2))}
            assert roles == {None, "repeat", "attention"}, roles
            # Stored by the worker for every kind of pair, the bytes the server would build.
            assert all(t.payload is not None and stored_json(t.payload) == side_json(t.data) for t in rows)

        checked = 0
        for tok in (ann, bob):
            while (stored := client.get("/api/me/next", headers={**bearer(tok), **PLAIN})).json()["status"] == "pair":
                pair = stored.json()
                assert "w" not in pair["A"] and "w" not in pair["B"], "participants must never see w"
                assert pair == _as_before(db, pair)
                with db.session() as s:  # as a pair rendered before migration 0008 is kept
                    for tid in (pair["A"]["trajectory_id"], pair["B"]["trajectory_id"]):
                        s.get(TrajRow, tid).payload = None
                built = client.get("/api/me/next", headers={**bearer(tok), **PLAIN})
                assert built.content == stored.content
                assert built.headers["etag"] == stored.headers["etag"]
                assert client.post("/api/me/votes", headers=bearer(tok), json={
                    "query_id": pair["query_id"], "choice": "A", "request_id": f"v{pair['query_id']}"}).status_code == 200
                checked += 1
        assert checked >= 6  # 2 x (2 pairs, a repeat, a check or more)


def test_pairs_rendered_before_the_migration_are_still_served(tmp_path):
    """Rendered, then the database taken back to 0007 (which drops the column) and up again:
    the pairs keep no payload, as those of a deployment upgraded in the middle of a round."""
    study = {**STUDY, "attention_rate": 0.0}
    with app_client(tmp_path) as client:
        created = client.post("/api/studies", json=study, headers=bearer(ADMIN)).json()
        sid, (ann, bob) = created["id"], (p["token"] for p in created["participants"])
        assert Worker(client.app.state.db, Renderer("scripted")).run_one()
        _start(client, sid)
        stored = client.get("/api/me/next", headers={**bearer(ann), **PLAIN})
        assert stored.json()["status"] == "pair"
        url = client.app.state.settings.url
    downgrade(url, "0007")
    with app_client(tmp_path) as client:  # its start migrates to head again
        db = client.app.state.db
        with db.read_session() as r:
            assert r.scalars(select(TrajRow.payload)).all() == [None] * 8
        built = client.get("/api/me/next", headers={**bearer(ann), **PLAIN})
        assert built.status_code == 200 and built.content == stored.content
        assert built.json() == _as_before(db, built.json())
        gz = client.get("/api/me/next", headers=bearer(ann))  # as a browser gets it
        assert gz.headers["content-encoding"] == "gzip" and gz.content == stored.content
        vote_round(client, ann, lambda n: "A")
        vote_round(client, bob, lambda n: "B")
        with db.read_session() as r:  # served, not written: a GET does not take the write lock
            assert r.scalars(select(TrajRow.payload)).all() == [None] * 8
        assert Worker(db, Renderer("scripted")).run_one()  # round 2, with a repeat of such a pair each
        with db.read_session() as r:
            new = r.scalars(select(TrajRow).where(TrajRow.id > 8)).all()
            assert {q.role for q in r.scalars(select(Query).where(Query.iteration == 2))} == {None, "repeat"}
            assert new and all(t.payload is not None and stored_json(t.payload) == side_json(t.data) for t in new)
