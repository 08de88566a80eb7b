"""The schema changes only through Alembic: models and migrations agree; down/up round-trips."""
from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import create_engine, inspect

from server.migrate import downgrade, upgrade
from server.models import Base
from tests.server.conftest import database_url_for


def test_models_match_migrations_and_round_trip(tmp_path):
    url = database_url_for(tmp_path) or f"sqlite:///{tmp_path / 'm.db'}"
    upgrade(url)
    engine = create_engine(url)
    with engine.connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"compare_type": True})
        assert compare_metadata(ctx, Base.metadata) == []
    tables = set(inspect(engine).get_table_names())
    assert {"study", "participant", "query", "vote", "trajectory", "job", "optimizer_state"} <= tables
    downgrade(url, "base")
    assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
    upgrade(url)
    assert set(inspect(engine).get_table_names()) == tables
    engine.dispose()
