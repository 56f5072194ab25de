"""studies: a study's definition and its jobs; the force each disturbance episode drew

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-16

- ``studies``: one row per study (``storage.models.Study``).
- ``jobs.study_id``: the study a training run or evaluation belongs to (NULL: none), indexed.
- ``evaluation_episodes.disturbance_n``: the magnitude of the force of a disturbance episode (N); the
  ``disturbance_recovery`` protocol draws one per episode. NULL on rows stored before it and on other kinds.

``ADD COLUMN`` in place on both backends, so the jobs table and its revision triggers (0003) stay as they are;
SQLite takes the foreign key inline (``REFERENCES``), PostgreSQL as a constraint.
"""
import sqlalchemy as sa
from alembic import op

import storage.models

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "studies",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=True),
        sa.Column("definition", sa.String(length=64), nullable=False),
        sa.Column("spec", sa.JSON(), nullable=False),
        sa.Column("evaluations", sa.JSON(), nullable=False),
        sa.Column("created_at", storage.models.UTCDateTime(timezone=True), nullable=False),
        sa.Column("cancelled_at", storage.models.UTCDateTime(timezone=True), nullable=True),
        sa.PrimaryKeyConstraint("id"),
    )
    if op.get_bind().dialect.name == "sqlite":  # alembic's add_column cannot add SQLite's inline reference
        op.execute("ALTER TABLE jobs ADD COLUMN study_id INTEGER REFERENCES studies (id) ON DELETE SET NULL")
    else:
        op.add_column("jobs", sa.Column("study_id", sa.Integer(), nullable=True))
        op.create_foreign_key("fk_jobs_study_id", "jobs", "studies", ["study_id"], ["id"], ondelete="SET NULL")
    op.create_index("ix_jobs_study_id", "jobs", ["study_id"])
    op.add_column("evaluation_episodes", sa.Column("disturbance_n", sa.Float(), nullable=True))


def downgrade() -> None:
    op.drop_column("evaluation_episodes", "disturbance_n")
    op.drop_index("ix_jobs_study_id", table_name="jobs")
    if op.get_bind().dialect.name == "sqlite":
        with op.batch_alter_table("jobs", recreate="never") as batch:
            batch.drop_column("study_id")
    else:
        op.drop_constraint("fk_jobs_study_id", "jobs", type_="foreignkey")
        op.drop_column("jobs", "study_id")
    op.drop_table("studies")
