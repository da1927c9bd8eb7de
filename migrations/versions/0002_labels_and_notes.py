"""People's labels and notes: who labelled a failure, and notes on a trial.

Revision ID: 0002
Revises: 0001
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("failures") as batch:
        batch.add_column(sa.Column("by", sa.String(length=64), nullable=False, server_default=""))
    op.create_table(
        "notes",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column(
            "trial_id",
            sa.Integer(),
            sa.ForeignKey("trials.id", name=op.f("fk_notes_trial_id_trials"), ondelete="CASCADE"),
            nullable=False,
        ),
        sa.Column("by", sa.String(length=64), nullable=False),
        sa.Column("text", sa.Text(), nullable=False),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_notes")),
    )
    with op.batch_alter_table("notes") as batch:
        batch.create_index(batch.f("ix_notes_trial_id"), ["trial_id"], unique=False)


def downgrade() -> None:
    op.drop_table("notes")
    with op.batch_alter_table("failures") as batch:
        batch.drop_column("by")
