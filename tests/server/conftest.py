"""A real uvicorn process on a real SQLite file, driven over real HTTP."""
from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

ADMIN = "test-admin-token-0123456789abcdef"
FAST_OPTIMIZER = {"n_update": 150, "n_sample": 200, "n_forward": 10}
#: The smallest study the in-process tests render (scripted controller, 20 steps).
TINY_STUDY = {"agents": 2, "steps": 20, "pairs_per_participant": 2, "iterations": 1,
              "optimizer": {"n_update": 20, "n_sample": 50, "n_forward": 4}}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: Set (e.g. postgresql+psycopg://postgres@127.0.0.1:5432/postgres) to run the whole server
#: suite against PostgreSQL: every server gets a fresh database created from this URL.
POSTGRES_URL = os.environ.get("PREFNAV_TEST_POSTGRES_URL")


def database_url_for(data_dir: Path) -> str | None:
    """A fresh database per test directory on PostgreSQL; None means the default SQLite file."""
    if not POSTGRES_URL:
        return None
    from sqlalchemy import create_engine, text

    name = "prefnav_test_" + hashlib.sha1(str(data_dir).encode()).hexdigest()[:16]
    marker = data_dir / ".pg_database"
    if not marker.exists():
        engine = create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT")
        with engine.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}"'))
            conn.execute(text(f'CREATE DATABASE "{name}"'))
        engine.dispose()
        marker.write_text(name)
    return POSTGRES_URL.rsplit("/", 1)[0] + "/" + name


class ServerProcess:
    log_level = "warning"  #: uvicorn's; "info" logs every request

    def __init__(self, data_dir: Path, extra_env: dict | None = None):
        self.data_dir = data_dir
        db_url = database_url_for(data_dir)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = {**os.environ, "PREFNAV_DATA_DIR": str(data_dir), "PREFNAV_ADMIN_TOKEN": ADMIN,
                    "PREFNAV_CONTROLLER": os.environ.get("PREFNAV_TEST_CONTROLLER", "policy"),
                    "PREFNAV_WORKER_POLL_S": "0.2", "PREFNAV_PORT": str(self.port), "OMP_NUM_THREADS": "1",
                    **({"PREFNAV_DATABASE_URL": db_url} if db_url else {}), **(extra_env or {})}
        self.proc: subprocess.Popen | None = None

    def argv(self) -> list[str]:
        """The server's command line (subclasses run it with another log level, or as ``prefnav serve``)."""
        return [sys.executable, "-m", "uvicorn", "server.app:create_app", "--factory", "--host", "127.0.0.1",
                "--port", str(self.port), "--log-level", self.log_level]

    def log(self) -> str:
        """Everything the server printed so far (stdout and stderr)."""
        return (self.data_dir / "server.log").read_text(errors="replace")

    def start(self) -> "ServerProcess":
        log = open(self.data_dir / "server.log", "ab")
        self.proc = subprocess.Popen(self.argv(), env=self.env, stdout=log, stderr=subprocess.STDOUT)
        deadline = time.time() + 60
        while time.time() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {self.log()[-3000:]}")
            try:
                if httpx.get(self.url + "/api/health", timeout=1).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        self.kill()  # else a server that starts late outlives the test and loads the machine for the next
        raise RuntimeError("server did not start")

    def kill(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.kill()


def _sqlite_url(data_dir: Path) -> str:
    return f"sqlite:///{data_dir / 'prefnav.db'}"


def _migrated(url: str):
    """In process: the database at ``url`` brought up by the real migrations. Dispose of it after."""
    from server.db import Database
    from server.migrate import upgrade

    upgrade(url)
    return Database(url)


def migrated_database(data_dir: Path):
    """A fresh migrated database: SQLite in ``data_dir``, or PostgreSQL where the suite runs on
    it (``PREFNAV_TEST_POSTGRES_URL``). Dispose of it after."""
    data_dir.mkdir(parents=True, exist_ok=True)
    return _migrated(database_url_for(data_dir) or _sqlite_url(data_dir))


@pytest.fixture
def migrated_db(tmp_path):
    """In process: a real SQLite file brought up by the real migrations (tests of what only
    SQLite has: its write lock, its WAL snapshots; and the viewer's, which no database changes)."""
    d = _migrated(_sqlite_url(tmp_path))
    yield d
    d.dispose()


@pytest.fixture
def migrated_any_db(tmp_path):
    """:func:`migrated_database`: the vote rules and the vote writer's transactions, on
    PostgreSQL too in the suite's PostgreSQL pass (its row locks and aborted transactions differ)."""
    d = migrated_database(tmp_path / "db")
    yield d
    d.dispose()


@pytest.fixture
def server(tmp_path):
    srv = ServerProcess(tmp_path).start()
    yield srv
    srv.stop()


@pytest.fixture
def admin():
    return {"Authorization": f"Bearer {ADMIN}"}


def bearer(token: str) -> dict:
    return {"Authorization": f"Bearer {token}"}


def open_tiny_study(db, name: str) -> tuple[int, str]:
    """In process: a one-participant :data:`TINY_STUDY` with round 1 rendered (scripted) and
    open; returns its id and ann's token."""
    from server import services as svc
    from server.render import Renderer
    from server.worker import Worker

    with db.session() as s:
        study, tokens = svc.create_study(s, name, ["ann"], **TINY_STUDY)
        study_id = study.id
    assert Worker(db, Renderer("scripted")).run_one()
    with db.session() as s:
        svc.start_iteration(s, study_id)
    return study_id, tokens[0][1]


def next_payload(votes, read, participant, if_none_match=None, accept_encoding=None):
    """In process, what ``GET /api/me/next`` answers and stores: ``server.api.next_answer``, then
    the pair's first showing stamped through ``votes`` (a ``VoteWriter``) before it is returned."""
    from server.api import next_answer

    answer, unshown = next_answer(read, participant, if_none_match, accept_encoding)
    if unshown is not None:
        votes.stamp_shown(unshown)
    return answer


def as_json(out) -> dict:
    """What :func:`next_payload` answers, as the client reads it: a pair comes as the
    bytes of a Response, a waiting or done status as a dict."""
    return out if isinstance(out, dict) else json.loads(out.body)


def vote_round(client, tok, pick) -> list[dict]:
    """A participant takes every open pair of the round, answering ``pick(pair)``; returns the pairs seen."""
    seen = []
    while (nxt := client.get("/api/me/next", headers=bearer(tok)).json())["status"] == "pair":
        seen.append(nxt)
        r = client.post("/api/me/votes", headers=bearer(tok), json={
            "query_id": nxt["query_id"], "choice": pick(nxt), "request_id": f"v{nxt['query_id']}"})
        assert r.status_code == 200, r.text
    return seen


def create_study(url: str, names, **settings) -> dict:
    body = {"name": "test study", "participants": list(names), "steps": 20, "agents": 3,
            "optimizer": FAST_OPTIMIZER, **settings}
    r = httpx.post(url + "/api/studies", json=body, headers={"Authorization": f"Bearer {ADMIN}"}, timeout=30)
    assert r.status_code == 201, r.text
    return r.json()


def wait_for(url: str, study_id: int, predicate, timeout: float = 120.0) -> dict:
    deadline = time.time() + timeout
    while time.time() < deadline:
        st = httpx.get(f"{url}/api/studies/{study_id}", headers={"Authorization": f"Bearer {ADMIN}"}, timeout=30).json()
        if predicate(st):
            return st
        if st.get("job") and st["job"]["status"] == "failed":
            raise AssertionError(f"job failed: {st['job']['error']}")
        time.sleep(0.2)
    raise AssertionError(f"timed out; last status {st}")
