"""Evaluations: the create body, the evaluation, its episodes."""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import Field

from app.schemas.common import MaxAttempts, PROVENANCE, Priority, _Out
from jobs.evaluation import EpisodeResult, EvaluationConfig
from jobs.vocabulary import JobStatusName


class EvaluationCreate(EvaluationConfig):
    """An evaluation of the run in the path (``run_id`` may be left out; if given it must match)."""

    run_id: int | None = Field(default=None, ge=1)
    priority: int = Priority
    max_attempts: int = MaxAttempts

    def evaluation_config(self) -> dict[str, Any]:
        return self.model_dump(exclude={"priority", "max_attempts", "run_id"})

class EvaluationEpisodeOut(EpisodeResult):
    """An evaluation episode as stored: its record (``jobs.evaluation.EpisodeResult``) and its recording."""

    recorded_episode_id: int | None = Field(description="the episode's recording (GET /api/episodes/{id}); null if not recorded")

class EvaluationOut(_Out):
    id: int
    run_id: int
    status: JobStatusName
    config: dict[str, Any]
    attempts: int
    max_attempts: int
    error: str | None
    episodes_done: int
    episodes_total: int | None
    progress: float
    summary: list[dict[str, Any]] | None = Field(description="per setting: success rate, mean length, ...")
    created_at: dt.datetime
    started_at: dt.datetime | None
    finished_at: dt.datetime | None
    provenance: dict[str, Any] | None = Field(None, description=PROVENANCE)
    episodes: list[EvaluationEpisodeOut] | None = None

class EpisodeOut(_Out):
    id: int
    evaluation_id: int
    run_id: int
    setting: float
    episode: int
    n_steps: int
    success: bool
    meta: dict[str, Any]
    created_at: dt.datetime
    replay_url: str
    trajectory: dict[str, Any] | None = None
