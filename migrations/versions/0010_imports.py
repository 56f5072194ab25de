"""imports: the bundles this database took in (``POST /api/imports``)

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-18

One row per bundle imported: its id (unique: a bundle is taken in once), where it came from (the manifest's
``source``), what it held, and the map from its job ids to this database's. A new table; nothing else changes.
"""
import sqlalchemy as sa
from alembic import op

import storage.models

revision = "0010"
down_revision = "0009"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "imports",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("bundle_id", sa.String(length=64), nullable=False),
        sa.Column("source", sa.JSON(), nullable=False),
        sa.Column("study_id", sa.Integer(), nullable=True),
        sa.Column("job_ids", sa.JSON(), nullable=False),
        sa.Column("summary", sa.JSON(), nullable=False),
        sa.Column("created_at", storage.models.UTCDateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["study_id"], ["studies.id"], ondelete="SET NULL"),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("bundle_id", name="uq_imports_bundle_id"),
    )


def downgrade() -> None:
    op.drop_table("imports")
