"""evaluation_episodes.reference_success: whether a disturbance episode's undisturbed reference inserted

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-17

The disturbance protocols run every start once without the push (the reference the end-effector offset is
measured against); its physical success is what a recovery is judged against (``app.services.study_report``).
NULL on rows stored before it and on other kinds. ``ADD COLUMN`` in place on both backends.
"""
import sqlalchemy as sa
from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("evaluation_episodes", sa.Column("reference_success", sa.Boolean(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("evaluation_episodes", schema=None) as batch_op:
        batch_op.drop_column("reference_success")
