"""The one way a job row is made: ``add_job``, inside the caller's transaction. ``storage.queue.enqueue`` (every
request's job) and ``storage.studies.queue_evaluations`` (a study's evaluations, in the transaction that marks
their run succeeded) both call it, so every job gets the same checks."""

from __future__ import annotations

from typing import Any

from sqlalchemy.orm import Session

from jobs.config import RUN_IDENTITY
from jobs.vocabulary import DEFAULT_MAX_ATTEMPTS, JOB_KINDS
from storage.models import Job


def add_job(
    s: Session,
    now,
    kind: str,
    config: dict[str, Any],
    *,
    priority: int = 0,
    max_attempts: int = DEFAULT_MAX_ATTEMPTS,
    run_id: int | None = None,
    sweep_id: int | None = None,
    study_id: int | None = None,
    total_timesteps: int | None = None,
    labels: dict[str, Any] | None = None,
) -> Job:
    """Add one queued job, available from ``now``, and flush it (its id is set). ``config`` must already be
    validated by its job kind (``jobs.validation``); ``labels``: a training run's filter columns, the options that name it
    (``jobs.config.RUN_IDENTITY``)."""
    if kind not in JOB_KINDS:
        raise ValueError(f"kind must be one of {list(JOB_KINDS)} (got {kind!r})")
    if max_attempts < 1:
        raise ValueError(f"max_attempts must be >= 1 (got {max_attempts})")
    labels = labels or {}
    unknown = set(labels) - set(RUN_IDENTITY)
    if unknown:
        raise ValueError(f"labels must be among {list(RUN_IDENTITY)} (got {sorted(unknown)})")
    job = Job(kind=kind, config=config, priority=priority, max_attempts=max_attempts, run_id=run_id, sweep_id=sweep_id,
              study_id=study_id, total_timesteps=total_timesteps, available_at=now, **labels)
    s.add(job)
    s.flush()
    return job
