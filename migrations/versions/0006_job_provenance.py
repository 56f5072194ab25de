"""jobs.provenance: what produced a job's results

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-15

One nullable JSON column: the code's version (its git commit where it ran from a checkout, else the package
version), the versions of Python, torch, stable-baselines3, gymnasium and pybullet, the host, the device and
the torch threads of the worker that ran the job's latest attempt. Rows from before stay NULL (unknown).

``ADD COLUMN`` / ``DROP COLUMN`` in place on both backends (SQLite 3.35+ drops a column without copying the
table), so the jobs table and its revision triggers (0003) stay as they are.
"""
import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("jobs", sa.Column("provenance", sa.JSON(), nullable=True))


def downgrade() -> None:
    op.drop_column("jobs", "provenance")
