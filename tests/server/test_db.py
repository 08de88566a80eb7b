"""The SQLite engine: concurrent writers on a real file, and the in-process write lock's hand-over."""
from __future__ import annotations

import threading

import pytest
from sqlalchemy import text

from server.db import Database


@pytest.fixture
def db(tmp_path):
    d = Database(f"sqlite:///{tmp_path / 'x.db'}")
    with d.session() as s:
        s.execute(text("CREATE TABLE t (id INTEGER PRIMARY KEY, v INTEGER NOT NULL)"))
    yield d
    d.dispose()


def test_concurrent_writers_all_commit_and_the_lock_is_free_afterwards(db):
    errors = []

    def write(i):
        try:
            for k in range(5):
                with db.session() as s:
                    n = s.execute(text("SELECT count(*) FROM t")).scalar()  # read, then write
                    s.execute(text("INSERT INTO t (v) VALUES (:v)"), {"v": n})
        except Exception as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=write, args=(i,)) for i in range(20)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    with db.read_session() as s:
        rows = s.execute(text("SELECT v FROM t ORDER BY id")).scalars().all()
    # Serialised writers: every transaction saw all earlier ones, so v counts 0, 1, 2, ...
    assert rows == list(range(100))
    assert not db.engine.write_lock.locked()


def test_a_failed_transaction_releases_the_write_lock(db):
    with pytest.raises(Exception):
        with db.session() as s:
            s.execute(text("INSERT INTO t (v) VALUES (NULL)"))  # NOT NULL violation
    assert not db.engine.write_lock.locked()
    with db.session() as s:
        s.execute(text("INSERT INTO t (v) VALUES (1)"))
    assert not db.engine.write_lock.locked()


def test_reads_do_not_take_the_write_lock(db):
    with db.session() as s:
        s.execute(text("INSERT INTO t (v) VALUES (7)"))
        assert db.engine.write_lock.locked()  # held for the open write transaction
        with db.read_session() as r:  # a reader still gets through (WAL snapshot)
            assert r.execute(text("SELECT count(*) FROM t")).scalar() == 0
    assert not db.engine.write_lock.locked()


@pytest.mark.parametrize("url", ["sqlite:///{tmp}/x.db", "postgresql+psycopg://u:p@127.0.0.1:1/none"])
def test_reads_and_writes_never_share_a_connection_pool(url, tmp_path):
    # No connection is made here: engines connect lazily.
    d = Database(url.format(tmp=tmp_path))
    try:
        assert d.read_engine is not d.engine and d.read_engine.pool is not d.engine.pool
    finally:
        d.dispose()
