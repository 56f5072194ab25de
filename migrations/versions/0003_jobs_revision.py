"""revisions: a change counter for jobs, bumped by triggers (the API's runs page caches on it)

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-12

Every insert, update or delete of a ``jobs`` row adds one to ``revisions.n`` where ``name = 'jobs'``, in
the same transaction, whoever writes it (API, workers, a person with psql). Readers read the counter first,
then what they derive from ``jobs``: what they read is at least as new as the counter they saw.

SQLite: row triggers (SQLite has one writer at a time, so the counter adds no contention).
PostgreSQL: a row trigger deferred to commit, so the counter's row lock is always the last lock a
transaction takes (an immediate trigger between two job-row locks could deadlock two transactions that
update two jobs in opposite orders).

Trap for later migrations: SQLite's batch mode (``op.batch_alter_table("jobs")``) copies the table and
drops the old one, and its triggers with it. A migration that batch-alters ``jobs`` must create the
triggers again (``create_jobs_triggers()`` below); tests/storage/test_queue.py checks them at head.
"""
import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

BUMP = "UPDATE revisions SET n = n + 1 WHERE name = 'jobs'"


def create_jobs_triggers() -> None:
    if op.get_context().dialect.name == "sqlite":
        for event in ("insert", "update", "delete"):
            op.execute(f"CREATE TRIGGER jobs_revision_{event} AFTER {event.upper()} ON jobs BEGIN {BUMP}; END")
    else:
        op.execute(f"CREATE FUNCTION bump_jobs_revision() RETURNS trigger LANGUAGE plpgsql AS $$ BEGIN {BUMP}; RETURN NULL; END $$")
        op.execute("CREATE CONSTRAINT TRIGGER jobs_revision AFTER INSERT OR UPDATE OR DELETE ON jobs "
                   "DEFERRABLE INITIALLY DEFERRED FOR EACH ROW EXECUTE FUNCTION bump_jobs_revision()")


def drop_jobs_triggers() -> None:
    if op.get_context().dialect.name == "sqlite":
        for event in ("insert", "update", "delete"):
            op.execute(f"DROP TRIGGER IF EXISTS jobs_revision_{event}")
    else:
        op.execute("DROP TRIGGER IF EXISTS jobs_revision ON jobs")
        op.execute("DROP FUNCTION IF EXISTS bump_jobs_revision()")


def upgrade() -> None:
    revisions = op.create_table(
        "revisions",
        sa.Column("name", sa.String(length=32), nullable=False),
        sa.Column("n", sa.BigInteger(), nullable=False),
        sa.PrimaryKeyConstraint("name"),
    )
    op.bulk_insert(revisions, [{"name": "jobs", "n": 0}])
    create_jobs_triggers()


def downgrade() -> None:
    drop_jobs_triggers()
    op.drop_table("revisions")
