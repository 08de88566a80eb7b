"""A job that failed for good stops its study until the experimenter runs it again.

The failure is a real one: the server is pointed at a policy checkpoint that is not there yet,
as when a deployment forgot to copy it; the experimenter copies it and retries.
"""
from __future__ import annotations

import shutil

import httpx
import pytest
from sqlalchemy import select
from typer.testing import CliRunner

from policies import DEFAULT_CHECKPOINT
from prefnav_cli import bots_cmds
from server import services as svc
from server.errors import Conflict
from server.models import Job, Study, Trajectory
from server.render import Renderer
from server.worker import Worker
from tests.server.conftest import ADMIN, ServerProcess, TINY_STUDY, create_study, wait_for

needs_policy = pytest.mark.skipif(not DEFAULT_CHECKPOINT.is_file(), reason="the shipped policy checkpoint is missing")


def _status(db, study_id: int) -> dict:
    with db.read_session() as r:
        return svc.status(r, r.get(Study, study_id))


@needs_policy
def test_a_job_that_failed_for_good_runs_again_after_retry(migrated_db, tmp_path):
    db = migrated_db
    checkpoint = tmp_path / "policy.pt"  # not there yet
    worker = Worker(db, Renderer("policy", checkpoint), attempts=2)
    with db.session() as s:
        study, _ = svc.create_study(s, "retry", ["ann"], **TINY_STUDY)
        study_id = study.id

    assert worker.run_one() and _status(db, study_id)["job"]["status"] == "pending"  # attempt 1 of 2
    assert worker.run_one()
    st = _status(db, study_id)
    assert st["job"]["status"] == "failed" and st["job"]["attempts"] == 2
    assert st["job"]["error"].startswith(f"PolicyLoadError: no policy checkpoint at {checkpoint}")
    assert st["next_action"] == "retry_job"
    assert not worker.run_one()  # a failed job is never claimed by itself
    with db.session() as s, pytest.raises(Conflict, match=rf"prepare job of iteration 1 failed after 2 attempts.*"
                                                           rf"POST /api/studies/{study_id}/retry"):
        svc.start_iteration(s, study_id)

    shutil.copyfile(DEFAULT_CHECKPOINT, checkpoint)  # the experimenter fixes the cause
    with db.session() as s:
        svc.retry_job(s, study_id)
    st = _status(db, study_id)
    assert (st["job"]["status"], st["job"]["attempts"], st["next_action"]) == ("pending", 0, "wait_for_render")
    assert "policy.pt" in st["job"]["error"]  # the last error stays until the next attempt ends
    with db.session() as s, pytest.raises(Conflict, match=r"no failed job \(its latest, prepare, is pending\)"):
        svc.retry_job(s, study_id)

    assert worker.run_one()
    st = _status(db, study_id)
    assert (st["job"]["status"], st["job"]["attempts"], st["job"]["error"]) == ("done", 1, None)
    assert st["next_action"] == "start_iteration" and st["prepared"] == 1
    with db.read_session() as r:
        assert set(r.scalars(select(Trajectory.controller).where(Trajectory.study_id == study_id))) == {"policy"}
        assert len(r.scalars(select(Job).where(Job.study_id == study_id)).all()) == 1  # run again, not copied
    with db.session() as s, pytest.raises(Conflict, match="is done"):
        svc.retry_job(s, study_id)
    assert _status(db, study_id)["job"] == st["job"]  # the refused retry changed nothing


def test_a_failed_validation_job_asks_for_a_retry_not_for_votes(migrated_db):
    """Before the retry existed, a study whose validation rendering had failed said wait_for_votes."""
    db = migrated_db
    worker = Worker(db, Renderer("scripted"))
    with db.session() as s:
        study, tokens = svc.create_study(s, "v", ["ann"], **{**TINY_STUDY, "validation_per_participant": 1})
        study_id = study.id
    assert worker.run_one()
    with db.session() as s:
        svc.start_iteration(s, study_id)
    with db.read_session() as read, db.session() as write:
        me = svc.participant_by_token(read, tokens[0][1])
        for q in read.scalars(select(svc.Query).where(svc.Query.participant_id == me.id)).all():
            svc.mark_shown(write, q.id)  # as /api/me/next does: only a pair shown takes a vote
            svc.cast_vote(write, me, q.id, "A", f"r{q.id}")
    assert worker.run_one()  # trains: the study is ready for validation
    with db.session() as s:
        svc.start_validation(s, study_id)
        s.flush()
        job = svc.latest_job(s, study_id)
        job.status, job.attempts, job.error = "failed", 3, "OSError: disk full"
    st = _status(db, study_id)
    assert (st["state"], st["next_action"]) == ("validating", "retry_job")
    with db.session() as s:
        svc.retry_job(s, study_id)
    assert worker.run_one()
    assert _status(db, study_id)["next_action"] == "wait_for_votes"


def test_retry_over_http_409s_with_nothing_failed_and_runs_a_failed_job(tmp_path):
    checkpoint = tmp_path / "later.pt"
    srv = ServerProcess(tmp_path, {"PREFNAV_CONTROLLER": "policy", "PREFNAV_POLICY": str(checkpoint),
                                   "PREFNAV_JOB_ATTEMPTS": "1"}).start()
    try:
        admin = {"Authorization": f"Bearer {ADMIN}"}
        created = create_study(srv.url, ["ann"], iterations=1)
        sid = created["id"]
        st = wait_for(srv.url, sid, lambda s: s["job"]["status"] == "failed")
        assert st["next_action"] == "retry_job"
        # Bots driving the study stop and say what to do; they do not retry by themselves.
        bots = CliRunner().invoke(bots_cmds.app, ["--utility", "cafe", "--timeout", "60", "--url", srv.url,
                                                  "--study", str(sid), "--tokens", created["participants"][0]["token"],
                                                  "--drive", "--admin-token", ADMIN])
        assert bots.exit_code == 1, bots.output
        assert "job failed: PolicyLoadError" in bots.output and f"POST /api/studies/{sid}/retry" in bots.output
        assert httpx.get(f"{srv.url}/api/studies/{sid}", headers=admin).json()["job"] == st["job"]
        r = httpx.post(f"{srv.url}/api/studies/{sid}/iterations", headers=admin)
        assert r.status_code == 409 and f"/api/studies/{sid}/retry" in r.json()["detail"]
        if not DEFAULT_CHECKPOINT.is_file():
            pytest.skip("the shipped policy checkpoint is missing")
        shutil.copyfile(DEFAULT_CHECKPOINT, checkpoint)
        r = httpx.post(f"{srv.url}/api/studies/{sid}/retry", headers=admin)
        assert r.status_code == 200, r.text
        assert r.json()["job"]["status"] in ("pending", "running", "done")
        st = wait_for(srv.url, sid, lambda s: s["next_action"] == "start_iteration")
        assert st["job"]["status"] == "done"
        r = httpx.post(f"{srv.url}/api/studies/{sid}/retry", headers=admin)
        assert r.status_code == 409 and "nothing to retry" in r.json()["detail"], r.text
        assert httpx.post(f"{srv.url}/api/studies/999/retry", headers=admin).status_code == 404
    finally:
        srv.stop()


def test_an_attempt_whose_end_was_not_recorded_runs_again_and_no_other_worker_takes_it(migrated_db):
    """The job fails and the database refuses the write that records it: the job stays marked
    running. This worker queues it again at its next poll (before: only a restart did, and a
    retry was refused, the job not being failed); a second worker on the database leaves it."""
    db = migrated_db
    with db.session() as s:
        study, _ = svc.create_study(s, "unclosed", ["ann"], **TINY_STUDY)
        study_id = study.id

    class RefusingOnce:
        """The database, refusing one write session when armed."""
        armed = False

        def session(self):
            if RefusingOnce.armed:
                RefusingOnce.armed = False
                raise RuntimeError("database is locked")
            return db.session()

        def read_session(self):
            return db.read_session()

    worker = Worker(db, Renderer("scripted"))
    worker.db = RefusingOnce()
    real_prepare = worker._prepare

    def failing_prepare(job):
        RefusingOnce.armed = True
        raise OSError("disk full")

    worker._prepare = failing_prepare
    with pytest.raises(RuntimeError, match="database is locked"):
        worker.run_one()
    assert _status(db, study_id)["job"]["status"] == "running"
    other = Worker(db, Renderer("scripted"))
    assert not other.run_one()  # for all it knows, the job is running in its worker
    assert _status(db, study_id)["job"]["status"] == "running"
    worker._prepare = real_prepare
    assert worker.run_one()
    st = _status(db, study_id)
    assert (st["job"]["status"], st["job"]["attempts"], st["next_action"]) == ("done", 2, "start_iteration")


def test_a_failed_attempt_waits_before_the_next_one(migrated_db, tmp_path):
    """A database restart or a full disk for a moment used to use up every attempt within a
    second: the next attempt now waits retry_delay_s, doubled after each failure, and the status
    says until when; an attempt that a restart interrupted, and the experimenter's retry, run at once."""
    from datetime import timedelta

    from server.models import Job, as_utc, utcnow

    db = migrated_db
    worker = Worker(db, Renderer("policy", tmp_path / "missing.pt"), attempts=3, retry_delay_s=60.0)
    with db.session() as s:
        study, _ = svc.create_study(s, "backoff", ["ann"], **TINY_STUDY)
        study_id = study.id
    now = utcnow()
    worker.clock = lambda: now

    def not_before():
        return _status(db, study_id)["job"]["not_before"]

    def at(t):
        worker.clock = lambda: t

    assert worker.run_one()  # attempt 1 fails at `now`
    assert as_utc(not_before()) == now + timedelta(seconds=60)
    at(now + timedelta(seconds=59))
    assert not worker.run_one()  # not yet due
    at(now + timedelta(seconds=60))
    assert worker.run_one()  # attempt 2 fails: now twice the wait
    assert as_utc(not_before()) == now + timedelta(seconds=60 + 120)
    at(now + timedelta(seconds=179))
    assert not worker.run_one()
    # A restart while waiting changes nothing; an attempt the restart interrupted runs at once.
    with db.session() as s:
        s.execute(svc.update(Job).where(Job.study_id == study_id).values(status="running", not_before=None))
    Worker(db, Renderer("scripted")).start_reset()
    assert worker.run_one()  # at 179 s: the interrupted attempt waits for nothing (and fails: 3 of 3)
    st = _status(db, study_id)
    assert (st["job"]["status"], st["job"]["attempts"], st["job"]["not_before"]) == ("failed", 3, None)
    with db.session() as s:  # the experimenter's retry runs at once
        svc.retry_job(s, study_id)
    assert worker.run_one() and _status(db, study_id)["job"]["attempts"] == 1
