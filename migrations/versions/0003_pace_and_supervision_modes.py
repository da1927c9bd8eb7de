"""Console trials: a pace (multiple of real time) per trial, and room for the longer supervision modes.

Revision ID: 0003
Revises: 0002
"""

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("trials") as batch:
        batch.add_column(sa.Column("pace", sa.Double(), nullable=True))
        batch.alter_column("supervision", existing_type=sa.String(length=16), type_=sa.String(length=24))


def downgrade() -> None:
    with op.batch_alter_table("trials") as batch:
        batch.alter_column("supervision", existing_type=sa.String(length=24), type_=sa.String(length=16))
        batch.drop_column("pace")
