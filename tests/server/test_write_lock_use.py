"""Who takes the SQLite write lock: votes wait on it, so reads that only look must not.

A participant's repeated or waiting requests for the next pair and the worker's idle polls
read without a write transaction; the first showing of a pair is stamped once. In process,
on a real SQLite file with the real migrations; write transactions are counted at BEGIN.
"""
from __future__ import annotations

import pytest
from sqlalchemy import event, func, select

from server import services as svc
from server.models import OptimizerState, Query, Study
from server.render import Renderer
from server.vote_batch import VoteWriter
from server.worker import Worker
from tests.server.conftest import TINY_STUDY as TINY, as_json, next_payload



@pytest.fixture
def db(migrated_db):
    d = migrated_db
    d.writes = 0

    def count(_conn):  # noqa: ANN001
        d.writes += 1

    event.listen(d.engine, "begin", count)
    d.votes = VoteWriter(d)  # stamps first showings, as the app's does
    yield d
    d.votes.close()


def _next(db, token: str) -> dict:
    with db.read_session() as read:
        me = svc.participant_by_token(read, token)
        return as_json(next_payload(db.votes, read, me))


def _vote(db, token: str, query_id: int, request_id: str):
    with db.read_session() as read, db.session() as write:
        me = svc.participant_by_token(read, token)
        return svc.cast_vote(write, me, query_id, "A", request_id)


def _shown_at(db, query_id: int):
    with db.read_session() as r:
        return r.scalar(select(Query.shown_at).where(Query.id == query_id))


@pytest.fixture
def study(db):
    with db.session() as s:
        study, tokens = svc.create_study(s, "locks", ["ann"], **TINY)
        study_id = study.id
    worker = Worker(db, Renderer("scripted"))
    assert worker.run_one()  # renders round 1
    return study_id, tokens[0][1], worker


def test_a_waiting_participant_polls_without_a_write_transaction(db, study):
    _, token, _ = study
    before = db.writes
    out = _next(db, token)  # the round is rendered but not started
    assert out["status"] == "waiting"
    assert db.writes == before


def test_first_showing_is_stamped_once_and_a_refetch_writes_nothing(db, study):
    study_id, token, _ = study
    with db.session() as s:
        svc.start_iteration(s, study_id)
    before = db.writes
    first = _next(db, token)
    assert first["status"] == "pair"
    assert db.writes == before + 1  # the stamp
    stamped = _shown_at(db, first["query_id"])
    assert stamped is not None

    before = db.writes
    again = _next(db, token)  # e.g. the page reloaded before voting
    assert again["query_id"] == first["query_id"]
    assert again["A"]["trajectory_id"] == first["A"]["trajectory_id"]
    assert db.writes == before
    assert _shown_at(db, first["query_id"]) == stamped

    _vote(db, token, first["query_id"], "r-1")
    second = _next(db, token)
    assert second["status"] == "pair" and second["query_id"] != first["query_id"]
    assert second["pair_number"] == 2
    assert _shown_at(db, second["query_id"]) is not None


def test_an_idle_worker_poll_takes_no_write_lock(db, study):
    _, _, worker = study
    before = db.writes
    assert worker.run_one() is False  # nothing pending
    assert db.writes == before


def test_jobs_load_optimizer_states_outside_write_transactions(db):
    """Loading a state (torch.load; on a fresh process also torch's first import) took up to a
    second; under the write lock every vote of every study waited for it."""
    written = []
    event.listen(db.engine, "before_cursor_execute",
                 lambda _c, _cur, statement, *_a: written.append(" ".join(statement.split())))
    with db.session() as s:
        study, tokens = svc.create_study(s, "jobs", ["ann"], **TINY)
        study_id = study.id
    worker = Worker(db, Renderer("scripted"))
    assert worker.run_one()  # prepare: stores state 0 and round 1
    with db.session() as s:
        svc.start_iteration(s, study_id)
    for i in range(TINY["pairs_per_participant"]):
        _vote(db, tokens[0][1], _next(db, tokens[0][1])["query_id"], f"v{i}")
    assert worker.run_one()  # train: loads state 0, advances, stores state 1
    with db.read_session() as r:
        assert r.get(Study, study_id).state == "ready"
        assert r.scalar(select(func.count()).select_from(OptimizerState)) == 2
    assert any(w.startswith("INSERT INTO optimizer_state") for w in written)
    # (checking that a state exists, by id, is cheap; reading the blob is what took the time)
    assert not [w for w in written if w.startswith("SELECT") and "optimizer_state.state" in w]
