"""vote.choice holds "equal" (the optional "about equal" answer) beside "A" and "B"

A study with ``allow_equal`` on takes a third answer. It is stored as such, never coerced to a
side, so the column is widened from one character to eight.

Revision ID: 0004
Revises: 0003
Create Date: 2027-01-10
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("vote") as batch:
        batch.alter_column("choice", existing_type=sa.String(1), type_=sa.String(8), existing_nullable=False)


def downgrade() -> None:
    # A tie cannot be written as one character: refuse rather than lose or change a vote.
    bind = op.get_bind()
    if bind.execute(sa.text("SELECT count(*) FROM vote WHERE choice NOT IN ('A', 'B')")).scalar():
        raise RuntimeError("cannot downgrade below 0004: the database holds 'equal' votes")
    with op.batch_alter_table("vote") as batch:
        batch.alter_column("choice", existing_type=sa.String(8), type_=sa.String(1), existing_nullable=False)
