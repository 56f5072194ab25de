"""Queue operations on the ``jobs`` table: enqueue, claim, heartbeat, complete, fail, cancel, requeue.

Semantics (docs/QUEUE.md): queued -> running -> succeeded | failed | cancelled, and back to
queued when a lease is lost. At-least-once: a job whose worker stops renewing its lease is claimed again
(its work must be idempotent: training resumes from its checkpoint). Every state change that a worker
makes names the worker, and only applies while that worker still holds the job, so a worker that lost its
lease can never overwrite what the job's next owner does.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from typing import Any, Iterable

from sqlalchemy import case, delete, func, select, update
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session

from storage.db import Database
from storage.idempotency import KeyClaim
from storage.idempotency import record as record_key
from jobs.vocabulary import FINISHED, JobStatus
from storage.job_rows import add_job
from storage.models import Job, Revision, Worker, utcnow
from storage.studies import queue_evaluations, reuse_run

BACKOFF_CAP_S = 3600.0


def _now(db: Database):
    """The clock that leases, backoffs and job timestamps are measured on. PostgreSQL: the server's ``now()``,
    evaluated in the statement itself, so that workers on machines whose clocks disagree still agree on when a
    lease runs out (a worker whose clock is slow would otherwise write leases that have already expired, and
    another worker would take its live job). SQLite: this host's clock, which every process using the file
    shares (SQLite's WAL works only on one host)."""
    return func.now() if db.backend == "postgresql" else utcnow()


class JobNotFound(LookupError):
    pass


class JobFinished(RuntimeError):
    """A change that only applies to unfinished jobs (cancel) asked of a finished one."""


@dataclasses.dataclass(frozen=True)
class Lease:
    """What a heartbeat learns: whether this worker still holds the job, and whether cancel was asked."""

    held: bool
    cancel_requested: bool


def enqueue(db: Database, kind: str, config: dict[str, Any], *, idempotency: KeyClaim | None = None, **fields: Any) -> Job:
    """Queue one job: ``storage.job_rows.add_job(kind, config, **fields)`` (its keywords: priority, max_attempts,
    run_id, sweep_id, study_id, total_timesteps, labels; ``config`` already validated by its job kind, see
    ``jobs.validation``) in a transaction of its own; ``idempotency``: the request's key, recorded in the same
    transaction (``storage/idempotency.py``; IntegrityError if taken)."""
    with db.transaction() as s:
        job = add_job(s, _now(db), kind, config, **fields)
        if idempotency is not None:
            record_key(s, idempotency, job.id)
        s.refresh(job)
        return job


def get_job(db: Database, job_id: int) -> Job:
    with db.read() as s:
        job = s.get(Job, job_id)
        if job is None:
            raise JobNotFound(f"no job with id {job_id}")
        return job


REVISION_SQL = "SELECT n FROM revisions WHERE name = 'jobs'"


def jobs_revision(s: Session) -> int:
    """The jobs table's change counter (migration 0003: triggers bump it on every insert, update and delete
    of a job row). Read it before what you derive from jobs, in the same session: on SQLite one deferred
    transaction sees one snapshot; on PostgreSQL later statements see at least the counter's commits."""
    return int(s.scalar(select(Revision.n).where(Revision.name == "jobs")))


def current_jobs_revision(db: Database) -> int:
    """``jobs_revision`` as a read of its own at the lowest cost (one statement on a pooled DBAPI connection,
    about 10 us on SQLite against 160 us through a Core connection): the API's cache check per request.
    Errors come as SQLAlchemy's (``OperationalError`` when the database is away), as from every other read."""
    dbapi = db.engine.dialect.loaded_dbapi
    try:
        conn = db.engine.raw_connection()  # back to the pool on close (a rollback there ends PostgreSQL's transaction)
        try:
            cursor = conn.cursor()
            cursor.execute(REVISION_SQL)
            return int(cursor.fetchone()[0])
        finally:
            conn.close()
    except dbapi.Error as exc:
        raise DBAPIError.instance(REVISION_SQL, None, exc, dbapi.Error) from exc


def _expire_leases(s: Session, now) -> None:
    """Running jobs whose lease ran out: back to queued (or failed when out of attempts, or cancelled
    when cancel was asked). Runs inside the claim's transaction, so a lost job is claimable at once."""
    expired = (Job.status == JobStatus.RUNNING) & (Job.lease_expires_at < now)
    s.execute(
        update(Job)
        .where(expired)
        .values(
            status=case(
                (Job.cancel_requested, JobStatus.CANCELLED.value),
                (Job.attempts >= Job.max_attempts, JobStatus.FAILED.value),
                else_=JobStatus.QUEUED.value,
            ),
            error=case(
                (Job.cancel_requested, Job.error),
                else_="lease expired: worker " + Job.worker_id + " stopped renewing it (killed or lost)",
            ),
            finished_at=case((Job.cancel_requested | (Job.attempts >= Job.max_attempts), now), else_=None),
            worker_id=None,
            lease_expires_at=None,
            available_at=now,
            updated_at=now,
        )
        .execution_options(synchronize_session=False)
    )


def claim(db: Database, worker_id: str, lease_s: float, kinds: Iterable[str] | None = None) -> Job | None:
    """Atomically take the next queued job (highest priority, then oldest) for ``worker_id``, or None.

    One ``UPDATE ... WHERE id IN (SELECT ... LIMIT 1) RETURNING``: on SQLite inside ``BEGIN IMMEDIATE``
    (one writer at a time, so no two workers can pick the same row); on PostgreSQL the subquery takes the row
    ``FOR UPDATE SKIP LOCKED`` so concurrent claimers skip each other's rows instead of waiting.
    """
    now = _now(db)
    with db.transaction() as s:
        _expire_leases(s, now)
        pick = select(Job.id).where(Job.status == JobStatus.QUEUED, Job.available_at <= now, Job.cancel_requested.is_(False))
        if kinds is not None:
            pick = pick.where(Job.kind.in_(list(kinds)))
        pick = pick.order_by(Job.priority.desc(), Job.id).limit(1)
        if db.backend == "postgresql":
            pick = pick.with_for_update(skip_locked=True)
        row = s.execute(
            update(Job)
            .where(Job.id.in_(pick.scalar_subquery()))
            .values(
                status=JobStatus.RUNNING.value,
                worker_id=worker_id,
                attempts=Job.attempts + 1,
                lease_expires_at=now + dt.timedelta(seconds=lease_s),
                started_at=case((Job.started_at.is_(None), now), else_=Job.started_at),
                updated_at=now,
            )
            .returning(Job.id)
            .execution_options(synchronize_session=False)
        ).first()
        if row is None:
            return None
        return s.get(Job, row[0])


def _owned(job_id: int, owner: str):
    return (Job.id == job_id) & (Job.worker_id == owner) & (Job.status == JobStatus.RUNNING)


def heartbeat(db: Database, job_id: int, worker_id: str, lease_s: float) -> Lease:
    """Renew the lease; tells whether the worker still holds the job and whether cancel was asked."""
    now = _now(db)
    with db.transaction() as s:
        row = s.execute(
            update(Job)
            .where(_owned(job_id, worker_id))
            .values(lease_expires_at=now + dt.timedelta(seconds=lease_s), updated_at=now)
            .returning(Job.cancel_requested)
            .execution_options(synchronize_session=False)
        ).first()
    return Lease(held=row is not None, cancel_requested=bool(row[0]) if row is not None else False)


def _update_owned(db: Database, job_id: int, owner: str, **values) -> bool:
    """Apply ``values`` to a job that ``owner`` still holds (its lease given up with them); False (nothing
    changed) otherwise. Every transition a worker makes out of ``running`` goes through here."""
    now = _now(db)
    with db.transaction() as s:
        return _update_owned_in(s, job_id, owner, now, **values)


def _update_owned_in(s: Session, job_id: int, owner: str, now, **values) -> bool:
    row = s.execute(
        update(Job)
        .where(_owned(job_id, owner))
        .values(lease_expires_at=None, updated_at=now, **values)
        .returning(Job.id)
        .execution_options(synchronize_session=False)
    ).first()
    return row is not None


def complete(db: Database, job_id: int, worker_id: str, result: dict[str, Any] | None = None) -> bool:
    """``running -> succeeded``, and a study's run gets its study's evaluations queued in the same transaction
    (``storage.studies``). False if this worker no longer holds the job (nothing changed)."""
    now = _now(db)
    with db.transaction() as s:
        if not _update_owned_in(s, job_id, worker_id, now, status=JobStatus.SUCCEEDED.value, result=result, error=None,
                                finished_at=now):
            return False
        queue_evaluations(s, job_id, now)
        return True


def reuse_for_study(db: Database, study_id: int, config: dict[str, Any]) -> int | None:
    """A run with exactly ``config`` taken into study ``study_id`` (``storage.studies.reuse_run``), on the queue's
    clock; its id, or None when there is none to take."""
    with db.transaction() as s:
        return reuse_run(s, study_id, config, _now(db))


def mark_cancelled(db: Database, job_id: int, worker_id: str, result: dict[str, Any] | None = None) -> bool:
    """``running -> cancelled`` after the job stopped at a cancel request (what it wrote is kept)."""
    return _update_owned(db, job_id, worker_id, status=JobStatus.CANCELLED.value, result=result, finished_at=_now(db))


def _queued_unless_cancelled():
    """Where a job would go back to the queue: ``cancelled`` instead if cancel was asked meanwhile."""
    return case((Job.cancel_requested, JobStatus.CANCELLED.value), else_=JobStatus.QUEUED.value)


def requeue(db: Database, job_id: int, worker_id: str) -> bool:
    """Give a running job back (a worker's warm or cold stop): queued, claimable at once, and the attempt
    not counted against its retries (the job did not fail). A job whose cancel was asked ends cancelled."""
    now = _now(db)
    return _update_owned(db, job_id, worker_id, status=_queued_unless_cancelled(), worker_id=None, attempts=Job.attempts - 1,
                         available_at=now, finished_at=case((Job.cancel_requested, now), else_=None))


@dataclasses.dataclass(frozen=True)
class RetryDecision:
    """What becomes of a failed attempt: ``retry`` after ``delay_s`` seconds, or the job ends failed."""

    retry: bool
    delay_s: float = 0.0


def retry_decision(attempts: int, max_attempts: int, *, retryable: bool, backoff_s: float) -> RetryDecision:
    """The retry rule, pure: another attempt while ``attempts < max_attempts`` and the error is one that
    retrying can fix, after ``backoff_s * 2**(attempts-1)`` seconds (capped at ``BACKOFF_CAP_S``)."""
    if not retryable or attempts >= max_attempts:
        return RetryDecision(retry=False)
    return RetryDecision(retry=True, delay_s=min(BACKOFF_CAP_S, backoff_s * 2 ** max(0, attempts - 1)))


def fail(db: Database, job_id: int, worker_id: str, error: str, *, retry: bool = True, backoff_s: float = 30.0) -> str | None:
    """A failed attempt: back to ``queued`` after a backoff while attempts remain and ``retry``
    (``retry_decision``), else ``failed``; ``cancelled`` instead of queued if cancel was asked. The error is
    kept either way. Returns the new status, or None if this worker no longer holds the job. One transaction:
    the read of the attempts, the decision and the write cannot interleave with another change of the job."""
    now = _now(db)
    with db.transaction() as s:
        query = select(Job.attempts, Job.max_attempts).where(Job.id == job_id)
        if db.backend == "postgresql":  # SQLite's BEGIN IMMEDIATE already holds the write lock
            query = query.with_for_update()
        job = s.execute(query).first()
        if job is None:
            raise JobNotFound(f"no job with id {job_id}")
        decision = retry_decision(job.attempts, job.max_attempts, retryable=retry, backoff_s=backoff_s)
        if decision.retry:
            ok = _update_owned_in(s, job_id, worker_id, now, status=_queued_unless_cancelled(), worker_id=None, error=error,
                                  available_at=now + dt.timedelta(seconds=decision.delay_s),
                                  finished_at=case((Job.cancel_requested, now), else_=None))
        else:
            ok = _update_owned_in(s, job_id, worker_id, now, status=JobStatus.FAILED.value, error=error, finished_at=now)
        if not ok:
            return None
        return s.scalar(select(Job.status).where(Job.id == job_id))


def cancel(db: Database, job_id: int) -> str:
    """Cancel a job: a queued one ends ``cancelled`` now; a running one is asked to stop (its worker sees it
    at the next heartbeat, the job stops at its next check and ends ``cancelled``). Returns the status after.
    Raises ``JobFinished`` for a finished job and ``JobNotFound`` for an unknown id."""
    now = _now(db)
    with db.transaction() as s:
        _expire_leases(s, now)  # a dead worker's job must not stay "running" (and uncancellable) until a claim
        job = s.get(Job, job_id)
        if job is None:
            raise JobNotFound(f"no job with id {job_id}")
        if job.status in FINISHED:
            raise JobFinished(f"job {job_id} is already {job.status}")
        if job.status == JobStatus.QUEUED:
            job.status, job.finished_at = JobStatus.CANCELLED.value, now
        else:
            job.cancel_requested = True
        job.updated_at = now
        return job.status


def set_provenance(db: Database, job_id: int, worker_id: str, provenance: dict[str, Any]) -> bool:
    """Record what runs this attempt of a job this worker holds (the code, the libraries, the machine)."""
    with db.transaction() as s:
        row = s.execute(update(Job).where(_owned(job_id, worker_id)).values(provenance=provenance)
                        .returning(Job.id).execution_options(synchronize_session=False)).first()
    return row is not None


def set_progress(s: Session, job_id: int, timesteps_done: int | None = None, latest_success_rate: float | None = None) -> None:
    values: dict[str, Any] = {"updated_at": utcnow()}
    if timesteps_done is not None:
        values["timesteps_done"] = timesteps_done
    if latest_success_rate is not None:
        values["latest_success_rate"] = latest_success_rate
    s.execute(update(Job).where(Job.id == job_id).values(**values).execution_options(synchronize_session=False))


# --- workers -----------------------------------------------------------------------------------------


def register_worker(db: Database, worker_id: str, hostname: str, pid: int, device: str, *,
                    slurm_job_id: str | None = None, slurm_node: str | None = None) -> None:
    now = _now(db)
    with db.transaction() as s:
        s.execute(delete(Worker).where(Worker.id == worker_id))
        s.add(Worker(id=worker_id, hostname=hostname, pid=pid, device=device, status="idle", started_at=now, heartbeat_at=now,
                     slurm_job_id=slurm_job_id, slurm_node=slurm_node))


def worker_heartbeat(db: Database, worker_id: str, status: str, current_job_id: int | None) -> None:
    with db.transaction() as s:
        s.execute(
            update(Worker)
            .where(Worker.id == worker_id)
            .values(status=status, current_job_id=current_job_id, heartbeat_at=_now(db))
            .execution_options(synchronize_session=False)
        )
