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
