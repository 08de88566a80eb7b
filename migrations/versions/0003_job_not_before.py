"""job.not_before: when a failed job's next attempt may start

The retry delay used to be read from the failure's time and the count of attempts, which also
delayed an attempt that a restart had interrupted after an earlier failure. The worker now
writes the time itself when an attempt fails; a pending job without it runs at once.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-18
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("job") as batch:  # adding a nullable column: no table rebuild on SQLite
        batch.add_column(sa.Column("not_before", sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("job") as batch:
        batch.drop_column("not_before")
