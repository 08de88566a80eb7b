"""The viewer's votes and first showings are written by the server's vote writer, like those of
``POST /api/me/votes`` and ``GET /api/me/next``: a write transaction of the viewer's own would
queue for the write lock (and an fsync) in front of the REST API's votes instead of sharing
their group commit. Over a real websocket (viser's protocol), real SQLite file and migrations;
every write transaction is seen at BEGIN, with the thread that began it."""
from __future__ import annotations

import asyncio
import threading

import pytest
from sqlalchemy import event, select

viser = pytest.importorskip("viser")
pytest.importorskip("websockets")

from server.models import Query, Vote  # noqa: E402
from server.viewer import StudyViewer  # noqa: E402
from server.vote_batch import VoteWriter  # noqa: E402
from tests.server.conftest import open_tiny_study  # noqa: E402
from tests.server.test_viewer_states import _watch_and_vote  # noqa: E402


def test_the_viewers_showings_and_votes_go_through_the_vote_writer(migrated_db):
    db = migrated_db
    study_id, token = open_tiny_study(db, "writer")
    began = []  # the thread of each write transaction from here on
    event.listen(db.engine, "begin", lambda _conn: began.append(threading.current_thread().name))
    votes = VoteWriter(db)
    viewer = StudyViewer(db, notify=lambda: None, port=0, votes=votes).start()
    try:
        asyncio.run(_watch_and_vote(viewer, token))  # shows pair 1, votes A, shows pair 2
    finally:
        viewer.stop()
        votes.close()
    with db.read_session() as r:
        first, second = r.scalars(select(Query).where(Query.study_id == study_id).order_by(Query.index)).all()
        assert r.scalar(select(Vote.choice).where(Vote.query_id == first.id)) == "A"
        assert first.shown_at is not None and second.shown_at is not None
    assert began and set(began) == {"prefnav-votes"}, began  # viser's threads wrote them before
    assert votes.batches == len(began) >= 2  # both showings and the vote, through the writer
