"""Evaluations of a run: create, list, one with its episodes, cancel."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select

from app.schemas import EvaluationCreate, EvaluationEpisodeOut, EvaluationOut
from app.services.runs import Jobs
from storage.enqueue import enqueue_evaluation
from storage.db import Database
from storage.idempotency import KeyClaim
from storage.models import EvaluationEpisode, Job


def evaluation_out(job: Job, episodes: list[EvaluationEpisode] | None = None) -> EvaluationOut:
    return EvaluationOut(
        id=job.id, run_id=job.run_id, status=job.status, config=job.config, attempts=job.attempts,
        max_attempts=job.max_attempts, error=job.error, episodes_done=job.timesteps_done,
        episodes_total=job.total_timesteps, progress=job.progress,
        summary=(job.result or {}).get("settings"), created_at=job.created_at, started_at=job.started_at,
        finished_at=job.finished_at, provenance=job.provenance,
        episodes=[EvaluationEpisodeOut.model_validate(e) for e in episodes] if episodes is not None else None,
    )


class EvaluationService:
    def __init__(self, db: Database, jobs: Jobs) -> None:
        self.db, self.jobs = db, jobs

    def create(self, run_id: int, body: dict[str, Any], *, priority: int, max_attempts: int,
               idempotency: KeyClaim | None = None) -> EvaluationOut:
        self.jobs.get(run_id, "train")
        job = enqueue_evaluation(self.db, {**body, "run_id": run_id}, priority=priority, max_attempts=max_attempts,
                                 idempotency=idempotency)
        return evaluation_out(job)

    def submit(self, body: EvaluationCreate, *, idempotency: KeyClaim | None = None) -> EvaluationOut:
        """The create route's call (``app.deps.Creates``); ``body.run_id`` is the path's run."""
        assert body.run_id is not None, "the route sets the path's run"
        return self.create(body.run_id, body.evaluation_config(), priority=body.priority, max_attempts=body.max_attempts,
                           idempotency=idempotency)

    def out(self, evaluation_id: int) -> EvaluationOut:
        return self.get(evaluation_id)

    def get(self, evaluation_id: int, *, with_episodes: bool = False) -> EvaluationOut:
        job = self.jobs.get(evaluation_id, "evaluate")
        return evaluation_out(job, self.episodes(evaluation_id) if with_episodes else None)

    def list(self, run_id: int) -> list[EvaluationOut]:
        self.jobs.get(run_id, "train")
        with self.db.read() as s:
            jobs = list(s.scalars(select(Job).where(Job.kind == "evaluate", Job.run_id == run_id).order_by(Job.id)))
        return [evaluation_out(j) for j in jobs]

    def episodes(self, evaluation_id: int) -> list[EvaluationEpisode]:
        with self.db.read() as s:
            return list(s.scalars(select(EvaluationEpisode).where(EvaluationEpisode.job_id == evaluation_id)
                                  .order_by(EvaluationEpisode.setting, EvaluationEpisode.episode)))

    def cancel(self, evaluation_id: int) -> EvaluationOut:
        return evaluation_out(self.jobs.cancel(evaluation_id, "evaluate"))
