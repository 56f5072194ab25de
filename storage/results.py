"""The writes of a job's results: metric points, evaluation episodes, artifacts, and deleting a run with all of it.

One invariant lives here: every write of a run's points also moves the run's ``updated_at`` in the same
transaction, so that ``(run, updated_at)`` names the content of its series (the API's series cache relies on
it: a cache check costs one row read). Each function takes the open session of its caller's transaction.
"""

from __future__ import annotations

from typing import Any, Iterable, Protocol

from sqlalchemy import delete, insert, select
from sqlalchemy.orm import Session

from storage.models import Artifact, EvaluationEpisode, Job, MetricPoint, RecordedEpisode
from storage.queue import set_progress


class Point(Protocol):
    """A metric point as the training function reports it (``worker.training.sinks.MetricPoint``)."""

    name: str
    value: float
    env_steps: int
    epoch: int
    wall_time_s: float


def append_points(s: Session, job_id: int, points: Iterable[Point], *, timesteps_done: int | None = None,
                  latest_success_rate: float | None = None) -> None:
    """Store points (``(job, name, env_steps)`` is unique: a point stored twice is an IntegrityError) and move
    the run's ``updated_at``, with its progress when given."""
    rows = [{"job_id": job_id, "name": p.name, "env_steps": p.env_steps, "epoch": p.epoch,
             "wall_time_s": p.wall_time_s, "value": p.value} for p in points]
    if rows:
        s.execute(insert(MetricPoint), rows)
    set_progress(s, job_id, timesteps_done=timesteps_done, latest_success_rate=latest_success_rate)


def discard_points_after(s: Session, job_id: int, env_steps: int) -> None:
    """A resumed run drops its points after the checkpoint it resumes from (they come again); ``env_steps``
    -1 drops them all (a run restarted from scratch). Its progress goes back with them."""
    s.execute(delete(MetricPoint).where(MetricPoint.job_id == job_id, MetricPoint.env_steps > env_steps))
    set_progress(s, job_id, timesteps_done=max(0, env_steps))


def record_episode(s: Session, evaluation_id: int, run_id: int, result: dict[str, Any], *, episodes_done: int,
                   recording: tuple[str, int, int, dict[str, Any]] | None = None) -> int | None:
    """One finished evaluation episode (``result``: the columns of ``EvaluationEpisode``), and its recording
    when one was stored (``(artifact key, size in bytes, steps, meta)``); the evaluation's progress with it.
    Returns the recorded episode's id, or None."""
    recorded_id = None
    if recording is not None:
        key, size, n_steps, meta = recording
        recorded_id = s.execute(
            insert(RecordedEpisode).values(
                job_id=evaluation_id, run_id=run_id, setting=result["setting"], episode=result["episode"],
                artifact_key=key, n_steps=n_steps, success=result["success"], meta=meta,
            ).returning(RecordedEpisode.id)
        ).scalar_one()
        s.add(Artifact(job_id=evaluation_id, kind="recording", key=key, size_bytes=size))
    s.add(EvaluationEpisode(**result, recorded_episode_id=recorded_id, job_id=evaluation_id))
    set_progress(s, evaluation_id, timesteps_done=episodes_done)
    return recorded_id


def register_artifacts(s: Session, job_id: int, files: Iterable[tuple[str, str, int]], *, env_steps: int | None = None) -> None:
    """Register (or update) a job's files: ``(kind, key, size in bytes)`` each."""
    existing = {a.key: a for a in s.scalars(select(Artifact).where(Artifact.job_id == job_id))}
    for kind, key, size in files:
        if key in existing:
            existing[key].size_bytes, existing[key].env_steps = size, env_steps
        else:
            s.add(Artifact(job_id=job_id, kind=kind, key=key, size_bytes=size, env_steps=env_steps))


def delete_run(s: Session, run_id: int) -> list[int]:
    """Delete a run's row and its evaluations' rows (their points, episodes and artifacts rows go with them:
    foreign keys cascade). Returns the evaluations' ids, whose files the caller deletes."""
    evaluation_ids = list(s.scalars(select(Job.id).where(Job.run_id == run_id)))
    s.execute(delete(Job).where(Job.run_id == run_id))
    s.execute(delete(Job).where(Job.id == run_id))
    return evaluation_ids
