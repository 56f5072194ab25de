"""Evaluations: the create body, the evaluation, its episodes."""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import Field

from app.schemas.common import MaxAttempts, PROVENANCE, Priority, _Out
from jobs.evaluation import EvaluationConfig
from jobs.vocabulary import JobStatusName


class EvaluationCreate(EvaluationConfig):
    """An evaluation of the run in the path (``run_id`` may be left out; if given it must match)."""

    run_id: int | None = Field(default=None, ge=1)
    priority: int = Priority
    max_attempts: int = MaxAttempts

    def evaluation_config(self) -> dict[str, Any]:
        return self.model_dump(exclude={"priority", "max_attempts", "run_id"})

class EvaluationEpisodeOut(_Out):
    setting: float
    episode: int
    seed: int
    success: bool
    episode_length: int
    first_success_step: int | None
    final_goal_distance_mm: float
    ee_offset_mm: float | None
    physical_success: bool | None = Field(
        None, description="inserted at the last step with no contact deeper than half the clearance while inserted")
    max_penetration_mm: float | None = Field(None, description="the episode's deepest contact penetration")
    max_penetration_inserted_mm: float | None = Field(None, description="the deepest while the peg was inserted")
    disturbance_n: float | None = Field(None, description="the push's force, N (disturbance kinds; disturbance_recovery draws it per episode)")
    reference_success: bool | None = Field(
        None, description="disturbance kinds: the same start without the push ended in a physical insertion")
    recorded_episode_id: int | None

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
