"""What one ``GET /api/me/next`` (and ``GET /api/me``) costs the database (issue 30, item 7): in
a burst of votes the server's time per request is its CPU, much of it SQLAlchemy's per statement
and per session, so the route checks the token and reads the pair in one read transaction, the
votes coming in the pair's own SELECT. The real app in process, a real SQLite file, the real migrations; statements
are counted on the engines as they reach SQLite."""
from __future__ import annotations

import pytest
from sqlalchemy import event

from server import services as svc
from server.render import Renderer
from server.worker import Worker
from tests.server.conftest import TINY_STUDY, bearer
from tests.server.inproc import app_client


@pytest.fixture
def open_pair(tmp_path):
    """A client of the app, and the token of a participant whose first pair was fetched once."""
    with app_client(tmp_path) as client:
        db = client.app.state.db
        with db.session() as s:
            study, tokens = svc.create_study(s, "cost", ["ann"], **TINY_STUDY)
            sid = study.id
        assert Worker(db, Renderer("scripted")).run_one()
        with db.session() as s:
            svc.start_iteration(s, sid)
        token = tokens[0][1]
        assert client.get("/api/me/next", headers=bearer(token)).json()["status"] == "pair"  # stamped now
        yield client, token


class Counter:
    def __init__(self, engine):
        self.transactions, self.statements = 0, []
        event.listen(engine, "begin", self._begin)
        event.listen(engine, "before_cursor_execute", self._statement)

    def _begin(self, _conn):
        self.transactions += 1

    def _statement(self, _conn, _cursor, statement, *_):
        if not statement.lstrip().upper().startswith("BEGIN"):
            self.statements.append(statement)


def test_a_pair_is_read_in_one_read_transaction_of_four_statements(open_pair):
    client, token = open_pair
    db = client.app.state.db
    reads, writes = Counter(db.read_engine), Counter(db.engine)
    r = client.get("/api/me/next", headers=bearer(token))
    assert r.status_code == 200 and r.json()["status"] == "pair"
    assert writes.transactions == 0  # shown before: nothing to stamp
    assert reads.transactions == 1, reads.statements
    # The participant, the study, the pair with its vote, the two sides.
    assert len(reads.statements) == 4, reads.statements
    assert sum(" vote" in s.lower() for s in reads.statements) == 1  # joined to the pair, no SELECT of its own


def test_the_one_transaction_still_refuses_bad_tokens(open_pair):
    client, _ = open_pair
    missing = client.get("/api/me/next")
    assert missing.status_code == 401 and missing.headers["www-authenticate"] == "Bearer"
    wrong = client.get("/api/me/next", headers=bearer("not-a-token"))
    assert wrong.status_code == 403 and "not a participant token" in wrong.text


def test_whose_token_is_answered_from_one_read_transaction(open_pair):
    client, token = open_pair
    reads = Counter(client.app.state.db.read_engine)
    r = client.get("/api/me", headers=bearer(token))
    assert r.status_code == 200 and r.json()["name"] == "ann" and r.json()["study_name"] == "cost"
    assert reads.transactions == 1 and len(reads.statements) == 2, reads.statements  # the participant, the study
    assert client.get("/api/me").status_code == 401
    assert client.get("/api/me", headers=bearer("not-a-token")).status_code == 403


def test_the_pairs_come_without_what_the_answer_does_not_read(open_pair):
    """The round's pairs are read without their w lists (JSON, parsed per row) and timestamps
    (parsed from text on SQLite), which no participant answer uses."""
    client, token = open_pair
    reads = Counter(client.app.state.db.read_engine)
    assert client.get("/api/me/next", headers=bearer(token)).status_code == 200
    (pairs,) = [s for s in reads.statements if "JOIN vote" in s]
    columns = pairs.split("FROM")[0]
    assert "shown_at" in columns and "traj1_id" in columns, columns
    for unread in ("w1", "w2", "created_at", "env_seed", "role"):
        assert unread not in columns, (unread, columns)


def test_the_participants_routes_are_matched_first(open_pair, monkeypatch):
    """A request is matched against the routes in order (twice: FastAPI matches, then handles):
    a participant's pair and vote are not tried against the experimenter's routes first."""
    from starlette.routing import Mount, Route

    client, token = open_pair
    tried: list[str] = []
    for cls in (Route, Mount):
        original = cls.matches

        def counting(self, scope, original=original):
            tried.append(getattr(self, "path", "?"))
            return original(self, scope)
        monkeypatch.setattr(cls, "matches", counting)
    assert client.get("/api/me/next", headers=bearer(token)).status_code == 200
    assert tried and not any(p.startswith("/api/studies") or p == "/docs" for p in tried), tried
    assert len(tried) <= 6, tried


def test_on_sqlite_a_participants_reads_take_no_hop_to_a_thread(open_pair, monkeypatch):
    """SQLite's reads run on the event loop (``Database.reads_inline``): the hop to a thread and
    back cost a burst of votes more than it let run beside them. A server database's hop."""
    import server.api as api
    from server.db import Database

    client, token = open_pair
    hops = []

    async def recording(fn, *args):
        hops.append(fn)
        return fn(*args)
    monkeypatch.setattr(api, "run_in_threadpool", recording)
    r = client.get("/api/me/next", headers=bearer(token))
    assert r.status_code == 200 and client.get("/api/me", headers=bearer(token)).status_code == 200
    vote = client.post("/api/me/votes", headers=bearer(token),
                       json={"query_id": r.json()["query_id"], "choice": "A", "request_id": "inline-1"})
    assert vote.status_code == 200, vote.text
    assert hops == []
    assert not Database("postgresql+psycopg://prefnav@127.0.0.1:1/prefnav").reads_inline
