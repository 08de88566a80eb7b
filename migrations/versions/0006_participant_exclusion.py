"""participant_exclusion: the log of excluding a participant's votes from training and including them again

One row per change, never updated or deleted (but with its study): whether the participant is
excluded from then on, why (the experimenter's note) and when. A participant's standing is the
latest row's (none: included). The training job rebuilds D_preference from the votes of the
participants included when it runs.

Revision ID: 0006
Revises: 0005
Create Date: 2027-01-12
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "participant_exclusion",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("study_id", sa.Integer(), sa.ForeignKey("study.id", ondelete="CASCADE"), nullable=False),
        sa.Column("participant_id", sa.Integer(), sa.ForeignKey("participant.id", ondelete="CASCADE"), nullable=False),
        sa.Column("excluded", sa.Boolean(), nullable=False),
        sa.Column("reason", sa.String(500), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_index("ix_participant_exclusion_study_id", "participant_exclusion", ["study_id"])


def downgrade() -> None:
    op.drop_index("ix_participant_exclusion_study_id", table_name="participant_exclusion")
    op.drop_table("participant_exclusion")
