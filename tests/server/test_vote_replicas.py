"""Several API replicas on one PostgreSQL database (issue 30, item 7): each has its own vote
writer, and their batches, each of first showings and votes in several studies, must never wait
on each other in a circle. A batch locks its studies, in id order, before it touches any pair
(``server.vote_batch``). With that lock taken out (each vote then locks its study in turn, as
before group commit) this test failed in 2 runs of 2, PostgreSQL detecting deadlocks in 11 and
12 ballots; a batch that stamps before it locks, which a reviewer's stress script caught in 10 of
100 runs, passed it twice: this load does not reach that rarer circle.

PostgreSQL only (the suite's PostgreSQL pass): SQLite has one write lock for the whole file.
"""
from __future__ import annotations

import random
import threading

import pytest
from sqlalchemy import func, select

from server import services as svc
from server.db import Database
from server.models import Query, Vote
from server.render import Renderer
from server.vote_batch import VoteWriter
from server.worker import Worker
from tests.server.conftest import POSTGRES_URL, TINY_STUDY, migrated_database

pytestmark = pytest.mark.skipif(not POSTGRES_URL, reason="replicas share a PostgreSQL database")

STUDIES, PARTICIPANTS, PAIRS, ROUNDS = 2, 6, 4, 6


def open_studies(db) -> list[tuple]:
    """``(participant, [query ids])`` for every participant of STUDIES open studies."""
    out = []
    for k in range(STUDIES):
        with db.session() as s:
            study, tokens = svc.create_study(s, f"replicas {k}", [f"p{i}" for i in range(PARTICIPANTS)],
                                             **{**TINY_STUDY, "pairs_per_participant": PAIRS})
            sid = study.id
        assert Worker(db, Renderer("scripted")).run_one()
        with db.session() as s:
            svc.start_iteration(s, sid)
            for _, tok in tokens:
                me = svc.participant_by_token(s, tok)
                out.append((me, s.scalars(select(Query.id).where(Query.participant_id == me.id)
                                          .order_by(Query.index)).all()))
    return out


def test_two_replicas_writing_showings_and_votes_at_once_never_deadlock(tmp_path):
    failures = []
    for r in range(ROUNDS):
        first = migrated_database(tmp_path / f"round{r}")
        second = Database(first.url)  # another replica: its own engine and vote writer
        writers = [VoteWriter(first), VoteWriter(second)]
        try:
            participants = open_studies(first)
            barrier = threading.Barrier(len(participants))
            errors: list[BaseException] = []

            def participant(me, qids, seed):
                rng = random.Random(seed)
                barrier.wait()
                try:
                    for i, qid in enumerate(qids):
                        # Shown through both replicas (the API and the viewer may both show
                        # it), then voted through either.
                        for w in rng.sample(writers, 2):
                            w.stamp_shown(qid)
                        rng.choice(writers).cast(me, qid, "A", f"{me.id}-{i}")
                except BaseException as exc:  # noqa: BLE001 - reported below
                    errors.append(exc)

            threads = [threading.Thread(target=participant, args=(me, qids, r * 100 + n))
                       for n, (me, qids) in enumerate(participants)]
            for t in threads:
                t.start()
            for t in threads:
                t.join(120)
            failures += errors
            with first.read_session() as read:
                stored = read.scalar(select(func.count()).select_from(Vote))
            if not errors:
                assert stored == STUDIES * PARTICIPANTS * PAIRS
        finally:
            for w in writers:
                w.close()
            second.dispose()
            first.dispose()
    assert not failures, f"{len(failures)} ballots failed, e.g. {failures[0]!r}"
