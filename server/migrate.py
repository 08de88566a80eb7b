"""Run Alembic programmatically: the server upgrades to head at start."""
from __future__ import annotations

import time
from pathlib import Path

from alembic import command
from alembic.config import Config
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import OperationalError

ROOT = Path(__file__).resolve().parent.parent


def alembic_config(url: str) -> Config:
    cfg = Config(str(ROOT / "alembic.ini"))
    cfg.set_main_option("script_location", str(ROOT / "migrations"))
    cfg.attributes["url"] = url
    return cfg


class DatabaseUnreachable(RuntimeError):
    """The database did not accept a connection within the wait."""


def wait_for_database(url: str, timeout_s: float, poll_s: float = 0.5) -> int:
    """Block until ``url`` accepts a connection; return how many attempts failed first.

    A server started beside its database (``docker compose --profile postgres up``, a
    restarted host) must not crash on the first refused connection: only an
    ``OperationalError`` (refused, not yet created, starting up) is retried, anything else
    (a bad URL, a missing driver) is raised at once.
    """
    engine = create_engine(url)
    deadline = time.monotonic() + timeout_s
    failures = 0
    try:
        while True:
            try:
                with engine.connect() as conn:
                    conn.execute(text("SELECT 1"))
                return failures
            except OperationalError as exc:
                failures += 1
                if time.monotonic() + poll_s > deadline:
                    text_ = str(exc.orig if exc.orig is not None else exc).strip()
                    reason = text_.splitlines()[0] if text_ else type(exc.orig or exc).__name__
                    raise DatabaseUnreachable(
                        f"database {make_url(url).render_as_string(hide_password=True)} did not accept a "
                        f"connection within {timeout_s:g} s ({failures} attempts): {reason}; check "
                        f"PREFNAV_DATABASE_URL, or wait longer with PREFNAV_DB_WAIT_S") from None
                time.sleep(poll_s)
    finally:
        engine.dispose()


def upgrade(url: str, revision: str = "head") -> None:
    command.upgrade(alembic_config(url), revision)


def downgrade(url: str, revision: str = "base") -> None:
    command.downgrade(alembic_config(url), revision)
