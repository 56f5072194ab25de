"""workers.slurm_job_id, workers.slurm_node: where a worker runs as a Slurm job

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-17

``dualarm workers slurm`` starts workers as the tasks of a Slurm job array; each records its job id
(``<array id>_<task>``) and node, for ``GET /api/workers`` and the UI. NULL for every other worker.
``ADD COLUMN`` in place on both backends.
"""
import sqlalchemy as sa
from alembic import op

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("workers", sa.Column("slurm_job_id", sa.String(length=64), nullable=True))
    op.add_column("workers", sa.Column("slurm_node", sa.String(length=255), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("workers", schema=None) as batch_op:
        batch_op.drop_column("slurm_node")
        batch_op.drop_column("slurm_job_id")
