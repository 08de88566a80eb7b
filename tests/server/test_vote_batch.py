"""Group commit of votes (issue 30, item 7): votes that arrive together share one transaction,
each keeps its own answer (stored, replayed or refused with the reason), and none is
acknowledged unless the transaction that holds it committed. A real SQLite file, the real
migrations; the HTTP case runs a real uvicorn server in this process, so that the test can count
the database's commits."""
from __future__ import annotations

import threading
import time

import httpx
import pytest
import uvicorn
from sqlalchemy import event, func, select

from server import services as svc
from server.errors import Conflict, NotFound
from server.models import Job, Participant, Query, Study, Vote
from server.render import Renderer
from server.vote_batch import VoteWriter, _Ballot
from server.worker import Worker
from tests.server.conftest import ADMIN, TINY_STUDY, bearer, free_port, migrated_database


def rendered_study(db, names, pairs=2, shown=True):
    """Round 1 open, every pair shown (unless ``shown`` is off); ``{name: (participant, [query ids])}``."""
    with db.session() as s:
        study, tokens = svc.create_study(s, "batch", names, **{**TINY_STUDY, "pairs_per_participant": pairs})
        sid = study.id
    assert Worker(db, Renderer("scripted")).run_one()
    with db.session() as s:
        svc.start_iteration(s, sid)
    out = {}
    with db.session() as s:
        for name, tok in tokens:
            me = svc.participant_by_token(s, tok)
            ids = s.scalars(select(Query.id).where(Query.participant_id == me.id).order_by(Query.index)).all()
            for qid in ids if shown else ():
                svc.mark_shown(s, qid)
            out[name] = (me, ids, tok)
    return sid, out


def stored(db) -> list[tuple]:
    with db.read_session() as r:
        return sorted(r.execute(select(Vote.query_id, Vote.choice, Vote.request_id)).all())


def test_one_transaction_answers_each_vote_as_one_at_a_time_would(migrated_any_db):
    db = migrated_any_db
    _, ps = rendered_study(db, ["ann", "bob"])
    ann, (qa1, qa2), _ = ps["ann"]
    bob, (qb1, _), _ = ps["bob"]
    writer = VoteWriter(db)
    try:
        batch = [_Ballot(ann, qa1, "A", "r1"),
                 _Ballot(ann, qa1, "A", "r1"),  # the same request again: replayed
                 _Ballot(ann, qa1, "B", "r2"),  # contradicts the first: 409
                 _Ballot(ann, qb1, "A", "r3"),  # bob's pair: 404
                 _Ballot(ann, qa2, "B", "r1"),  # request_id already used for another vote: 409
                 _Ballot(bob, qb1, "B", "rb")]
        writer._write(batch)
    finally:
        writer.close()
    assert [b.done.is_set() for b in batch] == [True] * 6
    assert batch[0].result["replayed"] is False and batch[1].result["replayed"] is True
    assert batch[1].result["vote_id"] == batch[0].result["vote_id"]
    assert isinstance(batch[2].error, Conflict) and "already has the vote A" in str(batch[2].error)
    assert isinstance(batch[3].error, NotFound)
    assert isinstance(batch[4].error, Conflict) and "request_id was already used" in str(batch[4].error)
    assert batch[5].result["choice"] == "B"
    assert stored(db) == sorted([(qa1, "A", "r1"), (qb1, "B", "rb")])
    assert writer.batches == 1


def _ballots(ps) -> list[_Ballot]:
    """First showings and votes in an order that tries each shortcut a batch takes: a vote on a
    pair before its first showing, showings stamped together, the round closed mid-batch and
    the votes after that."""
    ann, (qa1, qa2), _ = ps["ann"]
    bob, (qb1, qb2), _ = ps["bob"]

    def shown(qid):
        return _Ballot(None, qid, None, None, kind="shown")

    return [_Ballot(ann, qa1, "A", "r1"),  # not shown yet: 409, though its showing follows in the batch
            shown(qa1), _Ballot(ann, qa1, "A", "r2"), _Ballot(ann, qa1, "A", "r2"),  # stored, replayed
            shown(qa2), shown(qb1), shown(qb2), shown(qa1),
            _Ballot(ann, qa2, "B", "r2"),  # r2 is taken (by an earlier batch when in two): 409
            _Ballot(bob, qb1, "B", "rb1"),
            _Ballot(bob, qb2, "B", "rb1"),  # rb1 taken in this batch: 409
            _Ballot(ann, qa2, "B", "r3"),
            _Ballot(bob, qb2, "A", "rb2"),  # the round's last pair: the study goes to training
            _Ballot(bob, qb2, "A", "rb2"),  # replayed after the round closed
            _Ballot(ann, qa2, "A", "r4"),  # contradicts ann's vote: 409
            _Ballot(ann, qb1, "A", "r5")]  # bob's pair: 404


def _alone(db, b: _Ballot) -> None:
    try:
        with db.session() as s:
            if b.kind == "shown":
                svc.mark_shown(s, b.query_id)
                return
            vote, replayed = svc.cast_vote(s, b.participant, b.query_id, b.choice, b.request_id)
        b.result = {"vote_id": vote.id, "query_id": vote.query_id, "choice": vote.choice, "replayed": replayed}
    except (Conflict, NotFound) as exc:
        b.error = exc


def _outcome(db, study_id, ballots) -> tuple:
    answers = [(type(b.error).__name__, str(b.error)) if b.error is not None else
               {k: v for k, v in b.result.items() if k not in ("vote_id", "created_at")} if b.result else None
               for b in ballots]
    with db.read_session() as r:
        jobs = r.execute(select(Job.kind, Job.iteration).where(Job.study_id == study_id)).all()
        state = r.scalar(select(Study.state).where(Study.id == study_id))
        shown = r.scalar(select(func.count()).select_from(Query).where(Query.shown_at.is_not(None)))
    return answers, stored(db), state, sorted(jobs), shown


def test_a_batch_of_showings_and_votes_answers_as_each_alone_would(migrated_any_db, tmp_path):
    """The same ballots, once through the vote writer in one transaction and once each in a
    transaction of its own without the writer's shortcuts, on two fresh databases: every
    answer, the stored votes, the study's state and its jobs are the same."""
    alone_db = migrated_database(tmp_path / "alone")
    outcomes = []
    try:
        for db, together in ((migrated_any_db, True), (alone_db, False)):
            sid, ps = rendered_study(db, ["ann", "bob"], shown=False)
            ballots = _ballots(ps)
            if together:
                writer = VoteWriter(db)
                try:  # two batches: the second finds some request_ids taken in the database
                    writer._write(ballots[:4])
                    writer._write(ballots[4:])
                finally:
                    writer.close()
                assert writer.batches == 2
            else:  # the services alone, each ballot its own transaction, as before group commit
                for b in ballots:
                    _alone(db, b)
            outcomes.append(_outcome(db, sid, ballots))
    finally:
        alone_db.dispose()
    together, alone = outcomes
    assert together == alone
    answers, votes, state, jobs, shown = together
    assert answers[0][0] == "Conflict" and "has not been shown" in answers[0][1]
    assert [a["replayed"] for a in (answers[2], answers[3], answers[13])] == [False, True, True]
    assert [a[0] for a in (answers[8], answers[10], answers[14])] == ["Conflict"] * 3
    assert all("request_id was already used" in answers[i][1] for i in (8, 10))
    assert answers[15][0] == "NotFound"
    assert len(votes) == 4 and state == "training" and jobs == [("prepare", 1), ("train", 1)] and shown == 4


def test_a_batch_whose_commit_fails_acknowledges_none_of_its_votes(migrated_any_db):
    db = migrated_any_db
    _, ps = rendered_study(db, ["ann"])
    ann, (q1, q2), _ = ps["ann"]

    def refuse(_conn):
        raise OSError("disk full (test)")

    event.listen(db.engine, "commit", refuse)
    writer = VoteWriter(db)
    try:
        batch = [_Ballot(ann, q1, "A", "r1"), _Ballot(ann, q2, "B", "r2"),
                 _Ballot(ann, q1, "B", "r3")]  # refused for r1's vote, which the failed commit undid
        writer._write(batch)
        assert all(isinstance(b.error, OSError) and b.result is None for b in batch)
        with pytest.raises(OSError):
            writer.cast(ann, q1, "A", "r1")
        assert stored(db) == []
        event.remove(db.engine, "commit", refuse)
        assert writer.cast(ann, q1, "A", "r1")["replayed"] is False  # the client's retry, same request_id
    finally:
        writer.close()
    assert stored(db) == [(q1, "A", "r1")]


def test_a_failed_commit_is_answered_503_by_the_async_routes_and_stores_nothing(tmp_path):
    """The vote and the first showing are awaited on the event loop: a commit that fails reaches
    the client as 503 with what to do, not as a 500 or a hung request; a retry then succeeds."""
    from tests.server.conftest import open_tiny_study
    from tests.server.inproc import app_client

    with app_client(tmp_path) as client:
        db = client.app.state.db
        _, token = open_tiny_study(db, "failing commits")

        def refuse(_conn):
            raise OSError("disk full (test)")

        event.listen(db.engine, "commit", refuse)
        shown = client.get("/api/me/next", headers=bearer(token))
        assert shown.status_code == 503 and "could not be marked shown" in shown.json()["detail"], shown.text
        event.remove(db.engine, "commit", refuse)
        qid = client.get("/api/me/next", headers=bearer(token)).json()["query_id"]
        event.listen(db.engine, "commit", refuse)
        vote = {"query_id": qid, "choice": "A", "request_id": "r1"}
        refused = client.post("/api/me/votes", headers=bearer(token), json=vote)
        assert refused.status_code == 503 and "send it again with the same request_id" in refused.json()["detail"]
        assert stored(db) == []
        event.remove(db.engine, "commit", refuse)
        again = client.post("/api/me/votes", headers=bearer(token), json=vote)
        assert again.status_code == 200 and again.json()["replayed"] is False, again.text
    assert stored(db) == [(qid, "A", "r1")]


def test_fifty_votes_at_once_over_http_take_fewer_commits_than_votes(tmp_path):
    from server.app import create_app
    from server.config import Settings

    app = create_app(Settings(data_dir=tmp_path, admin_token=ADMIN, viser_enabled=False, gc_freeze=False,
                              controller="scripted", worker_poll_s=0.1), start_worker=True)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.time() + 60
        while not server.started and time.time() < deadline:
            time.sleep(0.05)
        names = [f"p{i}" for i in range(50)]
        created = httpx.post(url + "/api/studies", headers={"Authorization": f"Bearer {ADMIN}"}, timeout=60, json={
            "name": "burst", "participants": names, **{**TINY_STUDY, "pairs_per_participant": 1},
            "auto_advance": True}).json()
        sid = created["id"]
        while httpx.get(f"{url}/api/studies/{sid}", headers={"Authorization": f"Bearer {ADMIN}"}).json()["state"] != "collecting":
            assert time.time() < deadline + 60, "round 1 not rendered"
            time.sleep(0.1)
        commits = []
        event.listen(app.state.db.engine, "commit", lambda _c: commits.append(1))
        # 50 first showings at once: each is stamped through the same writer, so they share commits too.
        pairs, fetched = {}, threading.Barrier(50)

        def fetch(tok):
            fetched.wait()
            pairs[tok] = httpx.get(url + "/api/me/next", headers=bearer(tok), timeout=60).json()["query_id"]

        threads = [threading.Thread(target=fetch, args=(p["token"],)) for p in created["participants"]]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        stamps_committed = len(commits)
        assert len(pairs) == 50 and len(set(pairs.values())) == 50
        commits.clear()
        barrier, answers = threading.Barrier(50), []

        def vote(tok, qid):
            barrier.wait()
            r = httpx.post(url + "/api/me/votes", headers=bearer(tok), timeout=60,
                           json={"query_id": qid, "choice": "A", "request_id": f"r{qid}"})
            answers.append(r.status_code)

        threads = [threading.Thread(target=vote, args=item) for item in pairs.items()]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        votes_committed = len(commits)
    finally:
        server.should_exit = True
        thread.join(30)
    assert answers == [200] * 50
    with app.state.db.read_session() as r:
        assert r.scalar(select(func.count()).select_from(Vote)) == 50
        assert r.scalar(select(func.count()).select_from(Participant)) == 50
    # One per vote without group commit; with it, each transaction takes all the votes waiting.
    # (The worker's own commits, e.g. claiming the training job the last vote queued, are counted too.)
    assert votes_committed < 25, votes_committed
    # Fewer commits than first showings (one each before: 50). Fewer share a commit on
    # PostgreSQL, whose commits are quicker (25 of 50 there, under 25 on SQLite).
    assert stamps_committed < 50, stamps_committed
    with app.state.db.read_session() as r:
        assert r.scalar(select(func.count()).select_from(Query).where(Query.shown_at.is_not(None))) == 50
