"""env seeds 64-bit

A study seed of 2148 or more gives env seeds beyond 32 bits (``server.worker.env_seed``), which
PostgreSQL's INTEGER refused, so such a study could never render. SQLite's INTEGER holds 64
bits already: rebuilding its tables (Alembic's batch mode) would copy every trajectory for
nothing, so SQLite is left as it is (the models use INTEGER there too). On PostgreSQL the type
change rewrites both tables under an exclusive lock, once, at the first start of this version:
with many trajectories that start takes a while (votes wait, none is lost).

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-18
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

TABLES = ("trajectory", "query")


def upgrade() -> None:
    if op.get_bind().dialect.name == "sqlite":
        return
    for table in TABLES:
        op.alter_column(table, "env_seed", type_=sa.BigInteger(), existing_type=sa.Integer(), existing_nullable=False)


def downgrade() -> None:
    # Fails (out of range) while a stored seed needs more than 32 bits: nothing is cut short.
    if op.get_bind().dialect.name == "sqlite":
        return
    for table in TABLES:
        op.alter_column(table, "env_seed", type_=sa.Integer(), existing_type=sa.BigInteger(), existing_nullable=False)
