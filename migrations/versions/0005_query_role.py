"""query.role and query.repeat_of: repeated pairs and attention checks

A query is an ordinary pair of the optimiser (role NULL), a repeat of one of the participant's
earlier pairs with the sides swapped (role "repeat", repeat_of that query), or an attention
check (role "attention"). Only ordinary pairs enter the utility net.

Revision ID: 0005
Revises: 0004
Create Date: 2027-01-10
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("query") as batch:
        batch.add_column(sa.Column("role", sa.String(16), nullable=True))
        batch.add_column(sa.Column("repeat_of", sa.Integer(), nullable=True))
        batch.create_foreign_key("fk_query_repeat_of", "query", ["repeat_of"], ["id"], ondelete="SET NULL")


def downgrade() -> None:
    with op.batch_alter_table("query") as batch:
        batch.drop_constraint("fk_query_repeat_of", type_="foreignkey")
        batch.drop_column("repeat_of")
        batch.drop_column("role")
