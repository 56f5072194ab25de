"""Tables. Portable SQLAlchemy 2.x types only, so the same models run on SQLite and PostgreSQL.

A *job* is one unit of queued work: ``kind="train"`` (a training run; the API calls it a run) or
``kind="evaluate"`` (an evaluation of a training run, ``run_id`` pointing at that run's job). Times are
timezone-aware UTC.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import JSON, BigInteger, Boolean, DateTime, Float, ForeignKey, Index, Integer, String, Text, UniqueConstraint
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column
from sqlalchemy.types import TypeDecorator

from jobs.vocabulary import DEFAULT_MAX_ATTEMPTS, JobStatus


def utcnow() -> dt.datetime:
    return dt.datetime.now(dt.timezone.utc)


class UTCDateTime(TypeDecorator):
    """A timestamp stored as UTC and read back timezone-aware (SQLite keeps no zone; PostgreSQL's
    ``timestamptz`` does): one behaviour on both backends."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value, dialect):
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"naive datetime {value!r}: pass a timezone-aware UTC time")
        return value.astimezone(dt.timezone.utc)

    def process_result_value(self, value, dialect):
        if value is None:
            return None
        return value.replace(tzinfo=dt.timezone.utc) if value.tzinfo is None else value.astimezone(dt.timezone.utc)


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON, dt.datetime: UTCDateTime}


class Job(Base):
    __tablename__ = "jobs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    kind: Mapped[str] = mapped_column(String(16))
    status: Mapped[str] = mapped_column(String(16), default=JobStatus.QUEUED)  # jobs.vocabulary.JobStatus
    priority: Mapped[int] = mapped_column(Integer, default=0)  # higher first
    config: Mapped[dict[str, Any]] = mapped_column(JSON)
    run_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), default=None)
    sweep_id: Mapped[int | None] = mapped_column(ForeignKey("sweeps.id", ondelete="SET NULL"), default=None)
    # Migration 0007: the study the job belongs to (its training runs and the evaluations queued on them).
    study_id: Mapped[int | None] = mapped_column(ForeignKey("studies.id", ondelete="SET NULL"), default=None)
    # A training run's main config keys, copied out of ``config`` for filtering and sorting (None for evaluations).
    action_space: Mapped[str | None] = mapped_column(String(32), default=None)
    clearance_mm: Mapped[float | None] = mapped_column(Float, default=None)
    seed: Mapped[int | None] = mapped_column(BigInteger, default=None)
    preset: Mapped[str | None] = mapped_column(String(32), default=None)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    max_attempts: Mapped[int] = mapped_column(Integer, default=DEFAULT_MAX_ATTEMPTS)
    available_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    lease_expires_at: Mapped[dt.datetime | None] = mapped_column(default=None)
    worker_id: Mapped[str | None] = mapped_column(String(128), default=None)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    error: Mapped[str | None] = mapped_column(Text, default=None)
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON, default=None)
    # what ran the latest attempt: code version, library versions, host, device, threads (migration 0006)
    provenance: Mapped[dict[str, Any] | None] = mapped_column(JSON, default=None)
    timesteps_done: Mapped[int] = mapped_column(BigInteger, default=0)
    total_timesteps: Mapped[int | None] = mapped_column(BigInteger, default=None)
    latest_success_rate: Mapped[float | None] = mapped_column(Float, default=None)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    started_at: Mapped[dt.datetime | None] = mapped_column(default=None)
    finished_at: Mapped[dt.datetime | None] = mapped_column(default=None)
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    __table_args__ = (
        Index("ix_jobs_claim", "status", "priority", "id"),
        Index("ix_jobs_kind_status", "kind", "status"),
        Index("ix_jobs_run_id", "run_id"),
        Index("ix_jobs_sweep_id", "sweep_id"),
        Index("ix_jobs_study_id", "study_id"),
        Index("ix_jobs_kind_created", "kind", "created_at"),
        Index("ix_jobs_kind_id", "kind", "id"),  # the runs page's default order (newest first) without a sort
        Index("ix_jobs_kind_action_space", "kind", "action_space"),
    )

    @property
    def progress(self) -> float:
        if self.status == JobStatus.SUCCEEDED:
            return 1.0
        if not self.total_timesteps:
            return 0.0
        return min(1.0, self.timesteps_done / self.total_timesteps)


class Sweep(Base):
    """A grid of training runs: a base config and, per grid key, the values to combine."""

    __tablename__ = "sweeps"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str | None] = mapped_column(String(200), default=None)
    base: Mapped[dict[str, Any]] = mapped_column(JSON)
    grid: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class Study(Base):
    """A study (migration 0007): a definition's training grid and the evaluations queued on each of its runs
    when the run succeeds. ``spec``: the resolved definition as validated (``jobs.study.StudySpec``);
    ``evaluations``: per evaluation, its config without ``run_id`` and the run options it applies to, as
    ``storage.studies.queue_evaluations`` queues them."""

    __tablename__ = "studies"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str | None] = mapped_column(String(200), default=None)
    definition: Mapped[str] = mapped_column(String(64))
    spec: Mapped[dict[str, Any]] = mapped_column(JSON)
    evaluations: Mapped[list[Any]] = mapped_column(JSON)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    cancelled_at: Mapped[dt.datetime | None] = mapped_column(default=None)


class Import(Base):
    """A bundle taken in (migration 0010, ``storage.bundles``): once per ``bundle_id``. ``source``: the
    manifest's (host, database backend, dualarm version of the service that made it); ``job_ids``: ``{"<id in the bundle>": <id here>}``; ``summary``:
    what it held (runs, evaluations, requeued jobs, files)."""

    __tablename__ = "imports"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    bundle_id: Mapped[str] = mapped_column(String(64))
    source: Mapped[dict[str, Any]] = mapped_column(JSON)
    study_id: Mapped[int | None] = mapped_column(ForeignKey("studies.id", ondelete="SET NULL"), default=None)
    job_ids: Mapped[dict[str, Any]] = mapped_column(JSON)
    summary: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    __table_args__ = (UniqueConstraint("bundle_id", name="uq_imports_bundle_id"),)


class IdempotencyKey(Base):
    """An ``Idempotency-Key`` of a create, recorded with what it created (``storage/idempotency.py``)."""

    __tablename__ = "idempotency_keys"

    scope: Mapped[str] = mapped_column(String(32), primary_key=True)  # runs | evaluations | sweeps | studies
    key: Mapped[str] = mapped_column(String(255), primary_key=True)
    request_hash: Mapped[str] = mapped_column(String(64))
    resource_id: Mapped[int] = mapped_column(Integer)  # the run, evaluation or sweep it created
    response: Mapped[dict[str, Any] | None] = mapped_column(JSON, default=None)  # the first response's body
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow, index=True)


class MetricPoint(Base):
    """One value of one series of a training job. ``(job_id, name, env_steps)`` is unique: a resumed job
    first deletes the points after its checkpoint, so a point stored twice is a bug and raises."""

    __tablename__ = "metric_points"

    id: Mapped[int] = mapped_column(BigInteger().with_variant(Integer, "sqlite"), primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(64))
    env_steps: Mapped[int] = mapped_column(BigInteger)
    epoch: Mapped[int] = mapped_column(Integer)
    wall_time_s: Mapped[float] = mapped_column(Float)
    value: Mapped[float] = mapped_column(Float)

    __table_args__ = (UniqueConstraint("job_id", "name", "env_steps", name="uq_metric_points_job_name_step"),)


class EvaluationEpisode(Base):
    """One episode of an evaluation job, in one setting (``setting`` = the force in N, the offset in mm, ...)."""

    __tablename__ = "evaluation_episodes"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))
    setting: Mapped[float] = mapped_column(Float)
    episode: Mapped[int] = mapped_column(Integer)
    seed: Mapped[int] = mapped_column(BigInteger)
    success: Mapped[bool] = mapped_column(Boolean)
    episode_length: Mapped[int] = mapped_column(Integer)
    first_success_step: Mapped[int | None] = mapped_column(Integer, default=None)
    final_goal_distance_mm: Mapped[float] = mapped_column(Float)
    ee_offset_mm: Mapped[float | None] = mapped_column(Float, default=None)
    # Migration 0004; NULL on rows stored before it.
    physical_success: Mapped[bool | None] = mapped_column(Boolean, default=None)
    max_penetration_mm: Mapped[float | None] = mapped_column(Float, default=None)
    max_penetration_inserted_mm: Mapped[float | None] = mapped_column(Float, default=None)
    disturbance_n: Mapped[float | None] = mapped_column(Float, default=None)  # migration 0007: the force drawn
    # migration 0008: disturbance kinds, whether the same start without the push inserted physically
    reference_success: Mapped[bool | None] = mapped_column(Boolean, default=None)
    recorded_episode_id: Mapped[int | None] = mapped_column(ForeignKey("recorded_episodes.id", ondelete="SET NULL"), default=None)

    __table_args__ = (UniqueConstraint("job_id", "setting", "episode", name="uq_evaluation_episodes_job_setting_episode"),)


class RecordedEpisode(Base):
    """A recorded episode (the env's ``EpisodeRecording``), its bytes in the artifact store."""

    __tablename__ = "recorded_episodes"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))  # the evaluation job
    run_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))  # the training run it replays
    setting: Mapped[float] = mapped_column(Float)
    episode: Mapped[int] = mapped_column(Integer)
    artifact_key: Mapped[str] = mapped_column(String(512))
    n_steps: Mapped[int] = mapped_column(Integer)
    success: Mapped[bool] = mapped_column(Boolean)
    meta: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    __table_args__ = (UniqueConstraint("job_id", "setting", "episode", name="uq_recorded_episodes_job_setting_episode"),)


class Artifact(Base):
    """A file of a job in the artifact store (model, checkpoint, replay buffer, recording)."""

    __tablename__ = "artifacts"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(32))  # model | checkpoint_model | replay_buffer | counters | best_model | recording
    key: Mapped[str] = mapped_column(String(512), unique=True)
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    env_steps: Mapped[int | None] = mapped_column(BigInteger, default=None)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    __table_args__ = (Index("ix_artifacts_job_id", "job_id"),)


class Worker(Base):
    __tablename__ = "workers"

    id: Mapped[str] = mapped_column(String(128), primary_key=True)
    hostname: Mapped[str] = mapped_column(String(255))
    pid: Mapped[int] = mapped_column(Integer)
    device: Mapped[str] = mapped_column(String(16))
    status: Mapped[str] = mapped_column(String(16))  # jobs.vocabulary.WorkerStatus
    # where the worker runs as a Slurm job (``dualarm workers slurm``): its job id (``<array>_<task>``) and node
    slurm_job_id: Mapped[str | None] = mapped_column(String(64), default=None)
    slurm_node: Mapped[str | None] = mapped_column(String(255), default=None)
    current_job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"), default=None)
    started_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    heartbeat_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class Revision(Base):
    """A change counter per table, bumped by database triggers (migration 0003) on every insert, update and
    delete: one cheap read tells a reader whether anything it derived from that table may have changed."""

    __tablename__ = "revisions"

    name: Mapped[str] = mapped_column(String(32), primary_key=True)
    n: Mapped[int] = mapped_column(BigInteger, default=0)
