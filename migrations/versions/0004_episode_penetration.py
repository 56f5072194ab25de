"""evaluation_episodes: physical success and the deepest contact penetration of each episode

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15

Three nullable columns: ``physical_success`` (inserted at the last step with no contact deeper than half
the clearance while inserted), ``max_penetration_mm`` (the episode's deepest contact) and
``max_penetration_inserted_mm`` (the deepest while inserted). Rows stored before this migration keep NULL:
their penetration was never measured, and nothing reports them as physical.

Plain ``ADD COLUMN`` on both backends (SQLite adds a nullable column without copying the table); only the
downgrade needs SQLite's batch mode. ``jobs`` is not touched, so its revision triggers (0003) stay.
"""
import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

COLUMNS = (
    ("physical_success", sa.Boolean()),
    ("max_penetration_mm", sa.Float()),
    ("max_penetration_inserted_mm", sa.Float()),
)


def upgrade() -> None:
    for name, type_ in COLUMNS:
        op.add_column("evaluation_episodes", sa.Column(name, type_, nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("evaluation_episodes", schema=None) as batch_op:
        for name, _ in reversed(COLUMNS):
            batch_op.drop_column(name)
