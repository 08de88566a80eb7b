"""trajectory.payload: the side of a pair a participant gets, stored when the worker renders it

``GET /api/me/next`` decoded both trajectories of the pair from their files at every request
(17 % of the server's CPU under the vote load); the worker now stores each side as the
participant's browser gets it (``server.render.stored_side``). Rows rendered before this
revision keep NULL and are built at each request, as before.

Revision ID: 0008
Revises: 0007
Create Date: 2027-01-16
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None


# Plain ALTER TABLE, not a batch: SQLite's batch copies the table, every trajectory of every
# study, and dropping the old copy fails once queries reference it (foreign keys are on).
# SQLite drops a column itself since 3.35 (Python 3.11's has 3.40).


def upgrade() -> None:
    op.add_column("trajectory", sa.Column("payload", sa.LargeBinary(), nullable=True))


def downgrade() -> None:
    op.drop_column("trajectory", "payload")
