"""The participant's next pair is read from a session whose snapshot may predate the pair.

``/api/me/next`` checks the token in a read-only session, then picks and decodes the pair
(stamping its first showing in a write session). When the worker commits a round's
trajectories in between (a validation round, say), the read session's SQLite WAL snapshot
does not contain them. This reproduces that order of
events deterministically, in process, on a real SQLite file with the real migrations.
"""
from __future__ import annotations

import pytest
from sqlalchemy import func, select

from server import services as svc
from server.models import Trajectory as TrajRow
from server.render import Renderer
from server.vote_batch import VoteWriter
from server.worker import Worker
from tests.server.conftest import TINY_STUDY as TINY, as_json, next_payload



@pytest.fixture
def db(migrated_db):
    return migrated_db


def test_next_pair_sees_trajectories_committed_after_the_token_check(db):
    with db.session() as s:
        study, tokens = svc.create_study(s, "snapshot", ["ann"], **TINY)
        study_id = study.id
    worker = Worker(db, Renderer("scripted"), poll_s=0.05)

    with db.read_session() as read:
        me = svc.participant_by_token(read, tokens[0][1])  # the read snapshot starts here
        assert read.scalar(select(func.count()).select_from(TrajRow)) == 0

        # Meanwhile the worker renders the round and the experimenter opens it.
        assert worker.run_one()
        with db.session() as s:
            svc.start_iteration(s, study_id)
        # The old snapshot still holds: the new rows are invisible to it...
        assert read.scalar(select(func.count()).select_from(TrajRow)) == 0

        writer = VoteWriter(db)  # stamps the first showing, as the app's does
        payload = as_json(next_payload(writer, read, me))
        writer.close()
    # ...yet the pair comes back whole.
    assert payload["status"] == "pair"
    for side in ("A", "B"):
        assert payload[side]["trajectory_id"] >= 1
        assert payload[side]["steps"] == TINY["steps"]
        assert payload[side]["n_agents"] == TINY["agents"]
