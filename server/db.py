"""Engine and sessions. SQLite gets WAL, full fsync and foreign keys on every connection."""
from __future__ import annotations

import threading
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import create_engine, event
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session, sessionmaker


def make_engine(url: str, immediate: bool = True) -> Engine:
    """``immediate``: SQLite write transactions take the write lock at BEGIN (see below);
    the read-only engine leaves BEGIN deferred so that reads never wait on writers."""
    if url.startswith("sqlite"):
        path = url.split("///", 1)[-1]
        if path and path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        # SQLite connections are cheap; a pool as large as the request thread pool (40)
        # keeps concurrent participants from queueing on the pool rather than the database.
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30},
                               pool_size=20, max_overflow=30)

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn, _record):  # noqa: ANN001
            # We issue BEGIN ourselves (below); pysqlite's implicit one is deferred.
            dbapi_conn.isolation_level = None
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=FULL")  # an acknowledged vote survives power loss too
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.close()

        if not immediate:
            @event.listens_for(engine, "begin")
            def _begin_deferred(conn):  # noqa: ANN001
                conn.exec_driver_sql("BEGIN")

            return engine

        # Writers of this process queue on a Python lock before BEGIN IMMEDIATE. SQLite's own
        # busy handler polls with sleeps of up to 100 ms, so under a burst of concurrent votes an
        # unlucky request waited seconds while the database sat idle; a lock hands over at once.
        # (Other processes still meet the busy timeout.)
        writer = threading.Lock()
        HELD = "prefnav_write_lock"

        def _release(info) -> None:  # noqa: ANN001
            if info.pop(HELD, False):
                writer.release()

        @event.listens_for(engine, "begin")
        def _begin_immediate(conn):  # noqa: ANN001
            # A deferred transaction that reads, then writes, fails at once with "database is
            # locked" when another connection committed in between (WAL snapshots cannot be
            # upgraded; the busy timeout does not apply). Taking the write lock at BEGIN makes
            # concurrent requests queue instead.
            if not writer.acquire(timeout=30):
                raise TimeoutError("database write lock not acquired in 30 s")
            conn.info[HELD] = True
            try:
                conn.exec_driver_sql("BEGIN IMMEDIATE")
            except BaseException:
                _release(conn.info)
                raise

        # Released as the transaction ends (the COMMIT itself then overlaps the next writer's
        # BEGIN by a few milliseconds, which the busy timeout covers), and, as a safety net,
        # whenever a connection goes back to the pool.
        event.listen(engine, "commit", lambda conn: _release(conn.info))
        event.listen(engine, "rollback", lambda conn: _release(conn.info))
        event.listen(engine, "checkin", lambda _dbapi, record: _release(record.info))
        engine.write_lock = writer  # tests look at it
        return engine
    return create_engine(url, pool_pre_ping=True)


class Database:
    """Write sessions (SQLite: BEGIN IMMEDIATE) and read-only sessions (never block writers).

    Every write transaction of the process queues on one lock, votes among them, so whatever
    only reads (a participant's poll, the worker looking for jobs, loading an optimizer state)
    takes a read session, and slow work (decoding, encoding, training) stays outside writes."""

    def __init__(self, url: str):
        self.url = url
        self.engine = make_engine(url)
        # Reads get their own pool on every database. A request holds its read connection (the
        # token check) while it waits for a write one; with one shared pool, enough concurrent
        # requests each holding a read connection exhaust it and all wait for each other until
        # the pool times out (seen on PostgreSQL with 20 simultaneous votes). With two pools no
        # request holding a write connection ever waits for a read one, so they only queue.
        self.read_engine = make_engine(url, immediate=False)
        #: Whether a participant request's reads (``server.api.participant_read``) run on the event
        #: loop rather than in the thread pool. SQLite's are in process and never wait, neither for
        #: a lock (WAL) nor for the network, and the hop to a thread and back cost a burst of votes
        #: more than it let run beside them (benchmarks/server_load.py, docs/operations.md). The
        #: one slow read, a pair stored before migration 0009 (its sides built from their files,
        #: ~20 ms each), then holds the loop as long. A server database's reads would hold it for
        #: their round trips: they hop.
        self.reads_inline = self.engine.dialect.name == "sqlite"
        self.sessions = sessionmaker(self.engine, expire_on_commit=False)
        self.read_sessions = sessionmaker(self.read_engine, expire_on_commit=False)

    def dispose(self) -> None:
        self.engine.dispose()
        self.read_engine.dispose()

    @contextmanager
    def read_session(self):
        """Closing ends its transaction; what it loaded stays readable (detached, not expired)."""
        s: Session = self.read_sessions()
        try:
            yield s
        finally:
            s.close()

    @contextmanager
    def session(self):
        s: Session = self.sessions()
        try:
            yield s
            s.commit()
        except BaseException:
            s.rollback()
            raise
        finally:
            s.close()
