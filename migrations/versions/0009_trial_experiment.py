"""Each trial may belong to a named experiment (a sweep): its cells are found again to resume it.

Revision ID: 0009
Revises: 0008
"""

import sqlalchemy as sa
from alembic import op

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("trials") as batch:
        batch.add_column(sa.Column("experiment", sa.String(255), nullable=True))
        batch.create_index("ix_trials_experiment", ["experiment"])


def downgrade() -> None:
    with op.batch_alter_table("trials") as batch:
        batch.drop_index("ix_trials_experiment")
        batch.drop_column("experiment")
