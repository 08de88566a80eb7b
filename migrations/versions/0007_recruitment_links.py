"""recruitment links: a study's public join token and each participant slot's external id

``study.join_token_hash``: the SHA-256 of the study's public link token (``/join/<token>``), set
only in studies created with ``recruitment``. ``participant.external_id_hash``: the SHA-256 of
the study id and the external participant id (``?pid=``) that claimed the slot; the id itself
is never stored. One slot per external id per study (unique index).

Revision ID: 0007
Revises: 0006
Create Date: 2027-01-14
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("study") as batch:
        batch.add_column(sa.Column("join_token_hash", sa.String(64), nullable=True))
    with op.batch_alter_table("participant") as batch:
        batch.add_column(sa.Column("external_id_hash", sa.String(64), nullable=True))
    op.create_index("ix_study_join_token_hash", "study", ["join_token_hash"], unique=True)
    op.create_index("ix_participant_external_id", "participant", ["study_id", "external_id_hash"], unique=True)


def downgrade() -> None:
    op.drop_index("ix_participant_external_id", table_name="participant")
    op.drop_index("ix_study_join_token_hash", table_name="study")
    with op.batch_alter_table("participant") as batch:
        batch.drop_column("external_id_hash")
    with op.batch_alter_table("study") as batch:
        batch.drop_column("join_token_hash")
