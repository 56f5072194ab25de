"""index jobs (kind, id): list the newest runs without sorting all of them

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-12
"""
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # Measured on 10,000 runs (SQLite): GET /api/runs?limit=50 sorted all of them in a temporary B-tree
    # (9.4 ms a query); with this index it reads the first 50 in order.
    with op.batch_alter_table("jobs", schema=None) as batch_op:
        batch_op.create_index("ix_jobs_kind_id", ["kind", "id"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("jobs", schema=None) as batch_op:
        batch_op.drop_index("ix_jobs_kind_id")
