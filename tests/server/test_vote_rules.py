"""What a vote does in every case: stored once, replayed, refused with the reason, never lost.

In process, on a real SQLite file (PostgreSQL in the suite's PostgreSQL pass) with the real migrations; the HTTP layer adds only the
status codes (``tests/server/test_study_flow.py`` and the authorisation matrix cover those).
"""
from __future__ import annotations

import pytest
from sqlalchemy import func, select

from server import services as svc
from server.models import Participant, Query, Study, Vote
from server.render import Renderer
from server.worker import Worker
from tests.server.conftest import TINY_STUDY as TINY, as_json


@pytest.fixture
def db(migrated_any_db):
    return migrated_any_db


@pytest.fixture
def study(db):
    """A rendered study of two participants, round 1 not started; their query ids in order."""
    with db.session() as s:
        study, tokens = svc.create_study(s, "votes", ["ann", "bob"], **TINY)
        study_id = study.id
    assert Worker(db, Renderer("scripted")).run_one()
    tokens = dict(tokens)
    queries = {}
    with db.read_session() as r:
        for name, tok in tokens.items():
            me = svc.participant_by_token(r, tok)
            queries[name] = r.scalars(select(Query.id).where(Query.participant_id == me.id).order_by(Query.index)).all()
    return study_id, tokens, queries


def vote(db, token, query_id, choice="A", request_id="r", shown=True):
    """Cast a vote; ``shown``: first stamp the pair as shown, as /api/me/next and the viewer do."""
    with db.read_session() as read, db.session() as write:
        me = svc.participant_by_token(read, token)
        q = write.get(Query, query_id)
        if shown and q is not None and q.participant_id == me.id:
            svc.mark_shown(write, query_id)
        v, replayed = svc.cast_vote(write, me, query_id, choice, request_id)
        return v.id, v.query_id, v.choice, replayed


def n_votes(db) -> int:
    with db.read_session() as r:
        return r.scalar(select(func.count()).select_from(Vote))


def state(db, study_id):
    with db.read_session() as r:
        return r.get(Study, study_id).state


def start(db, study_id):
    with db.session() as s:
        svc.start_iteration(s, study_id)


def test_a_vote_before_the_round_opens_is_refused_and_nothing_is_stored(db, study):
    study_id, tok, qs = study
    with pytest.raises(svc.Conflict, match="not open for votes") as err:
        vote(db, tok["ann"], qs["ann"][0], request_id="early")
    assert err.value.extra["state"] == "draft"
    assert n_votes(db) == 0
    start(db, study_id)
    assert vote(db, tok["ann"], qs["ann"][0], request_id="early")[3] is False
    assert n_votes(db) == 1


def test_a_pair_not_shown_yet_takes_no_vote(db, study):
    """Query ids are sequential: before, a participant could judge their later pairs unseen (the
    REST API took a vote on any open query of theirs). Pairs are shown, and judged, in turn."""
    from tests.server.conftest import next_payload
    from server.vote_batch import VoteWriter

    study_id, tok, qs = study
    start(db, study_id)
    writer = VoteWriter(db)  # the first showing is stamped through it, as in the app

    def shown_next():
        with db.read_session() as read:
            return as_json(next_payload(writer, read, svc.participant_by_token(read, tok["ann"])))["query_id"]

    for blind in qs["ann"]:
        with pytest.raises(svc.Conflict, match=rf"query {blind} has not been shown to you yet; GET /api/me/next"):
            vote(db, tok["ann"], blind, request_id=f"blind-{blind}", shown=False)
    assert n_votes(db) == 0
    assert shown_next() == qs["ann"][0]
    with pytest.raises(svc.Conflict, match=f"query {qs['ann'][1]} has not been shown"):
        vote(db, tok["ann"], qs["ann"][1], request_id="ahead", shown=False)  # the next one, not yet
    assert vote(db, tok["ann"], qs["ann"][0], request_id="first", shown=False)[3] is False
    assert shown_next() == qs["ann"][1]
    assert vote(db, tok["ann"], qs["ann"][1], request_id="second", shown=False)[3] is False
    assert n_votes(db) == 2
    writer.close()


def test_replays_and_contradictions(db, study):
    study_id, tok, qs = study
    start(db, study_id)
    first = vote(db, tok["ann"], qs["ann"][0], "A", "r1")
    assert first[3] is False
    # The same request again, and the same choice under a new request id: the stored vote.
    assert vote(db, tok["ann"], qs["ann"][0], "A", "r1") == (*first[:3], True)
    assert vote(db, tok["ann"], qs["ann"][0], "A", "r2") == (*first[:3], True)
    # The other choice on the same query: refused, the first stands.
    with pytest.raises(svc.Conflict, match="already has the vote A"):
        vote(db, tok["ann"], qs["ann"][0], "B", "r3")
    # A request id reused for another query: refused, that query stays open.
    with pytest.raises(svc.Conflict, match="already used for a different vote"):
        vote(db, tok["ann"], qs["ann"][1], "B", "r1")
    assert n_votes(db) == 1


def test_another_participants_query_is_not_found(db, study):
    study_id, tok, qs = study
    start(db, study_id)
    with pytest.raises(svc.NotFound):
        vote(db, tok["ann"], qs["bob"][0])
    with pytest.raises(svc.NotFound):
        vote(db, tok["ann"], 10_000)
    assert n_votes(db) == 0


def test_the_last_vote_closes_the_round_and_its_retry_is_still_a_replay(db, study):
    study_id, tok, qs = study
    start(db, study_id)
    order = [("ann", 0), ("bob", 0), ("ann", 1), ("bob", 1)]
    for i, (name, k) in enumerate(order):
        assert state(db, study_id) == "collecting"
        last = vote(db, tok[name], qs[name][k], "B", f"v{i}")
    assert state(db, study_id) == "training"  # the last vote queued the training job
    # The client did not see the answer and retries: acknowledged, not refused.
    assert vote(db, tok["bob"], qs["bob"][1], "B", "v3") == (*last[:3], True)
    assert n_votes(db) == 4


def test_next_action_follows_a_whole_study_and_waits_for_the_validation_pairs(db):
    """What the experimenter is told to do next, step by step, with the worker run by hand."""
    worker = Worker(db, Renderer("scripted"))
    with db.session() as s:
        study, tokens = svc.create_study(s, "steps", ["ann"], **{**TINY, "validation_per_participant": 2})
        study_id = study.id

    def next_action():
        with db.read_session() as r:
            return svc.status(r, r.get(Study, study_id))["next_action"]

    def vote_all(token):
        with db.read_session() as r:
            me = svc.participant_by_token(r, token)
            open_ids = [q.id for q in r.scalars(select(Query).where(Query.participant_id == me.id,
                                                                    *svc._open_queries(r.get(Study, study_id))))]
        for i, qid in enumerate(open_ids):
            vote(db, token, qid, request_id=f"{qid}-{i}")

    (_, token), = tokens
    assert next_action() == "wait_for_render"
    assert worker.run_one()  # renders round 1
    assert next_action() == "start_iteration"
    start(db, study_id)
    assert next_action() == "wait_for_votes"
    vote_all(token)
    assert next_action() == "wait_for_training"
    assert worker.run_one()  # trains on round 1: the last iteration
    assert next_action() == "start_validation"
    with db.session() as s:
        svc.start_validation(s, study_id)
    assert next_action() == "wait_for_render"  # validation pairs not rendered: nothing to vote on
    with db.read_session() as r:  # not "Thank you! Waiting for the others": nobody has voted yet
        told = svc.next_for(r, svc.participant_by_token(r, token))
    assert told["status"] == "waiting" and "being prepared" in told["message"], told
    assert worker.run_one()
    assert next_action() == "wait_for_votes"
    vote_all(token)
    assert state(db, study_id) == "done" and next_action() == "none"


def test_a_study_without_validation_is_done_after_its_last_iteration(db):
    """validation_per_participant = 0: after the last round's training the study ends, instead
    of offering a validation that start_validation must refuse (found by review)."""
    worker = Worker(db, Renderer("scripted"))
    with db.session() as s:
        study, tokens = svc.create_study(s, "no validation", ["ann"], **{**TINY, "validation_per_participant": 0})
        study_id = study.id
    assert worker.run_one()
    start(db, study_id)
    (_, token), = tokens
    with db.read_session() as r:
        me = svc.participant_by_token(r, token)
        open_ids = [q.id for q in r.scalars(select(Query).where(Query.participant_id == me.id))]
    for qid in open_ids:
        vote(db, token, qid, request_id=f"r{qid}")
    assert worker.run_one()  # trains on the only round
    with db.read_session() as r:
        st = svc.status(r, r.get(Study, study_id))
        nxt = svc.next_for(r, r.get(Participant, me.id))
    assert (st["state"], st["next_action"]) == ("done", "none") and st["w_best"] is not None
    assert nxt["status"] == "done"
    with db.session() as s, pytest.raises(svc.Conflict, match=r"^the study is done: it has no validation \(validation_per_participant 0\)$"):
        svc.start_validation(s, study_id)

    # A study trained before this rule sits at ready, offered a validation: starting it ends it.
    with db.session() as s:
        s.get(Study, study_id).state = "ready"
    with db.session() as s:
        assert svc.start_validation(s, study_id).state == "done"
    assert state(db, study_id) == "done"


def test_env_seeds_are_distinct_for_the_largest_study_the_api_accepts():
    """100 participants x 20 pairs per round, 50 rounds, 100 x 50 validation judgements, two
    adjacent study seeds: no two queries share an env seed (with 1000 per round, 1000+ queries
    of one round took the next round's seeds)."""
    from server.worker import env_seed

    seeds = []
    for seed in (0, 1):
        study = Study(settings={"seed": seed})
        seeds += [env_seed(study, svc.OPTIMIZE, k, i) for k in range(1, 51) for i in range(2000)]
        seeds += [env_seed(study, svc.VALIDATION, 51, i) for i in range(5000)]
    assert len(set(seeds)) == len(seeds) == 2 * (50 * 2000 + 5000)
