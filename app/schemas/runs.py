"""Training runs: the create body, the run, its config, its metric series."""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import BaseModel, Field

from app.schemas.common import MaxAttempts, PROVENANCE, Priority, _Out
from jobs.config import TrainConfig
from jobs.vocabulary import JobStatusName, XAxis


class RunCreate(TrainConfig):
    """A training run: the training config (docs/TRAINING.md) plus its place in the queue. Validated once, here:
    the queue takes it as the TrainConfig it is (``storage.enqueue.enqueue_training`` stores its config fields)."""

    priority: int = Priority
    max_attempts: int = MaxAttempts

class RunOut(_Out):
    id: int
    name: str
    status: JobStatusName
    config: TrainConfig | dict[str, Any] = Field(
        description="the run's training config (TrainConfig, every field); a config stored by an older version "
                    "that today's model refuses comes as it was stored")
    action_space: str | None
    clearance_mm: float | None
    seed: int | None
    preset: str | None
    sweep_id: int | None
    priority: int
    attempts: int
    max_attempts: int
    cancel_requested: bool
    error: str | None
    result: dict[str, Any] | None
    timesteps_done: int
    total_timesteps: int | None
    progress: float = Field(description="fraction 0-1 of the run's budget")
    latest_success_rate: float | None
    worker_id: str | None
    created_at: dt.datetime
    started_at: dt.datetime | None
    finished_at: dt.datetime | None
    updated_at: dt.datetime
    duration_s: float | None = Field(description="started to finished (or to now while running)")
    provenance: dict[str, Any] | None = Field(None, description=PROVENANCE)

class MetricPointOut(BaseModel):
    x: int
    value: float
    min: float
    max: float

class MetricSeries(BaseModel):
    run_id: int
    name: str
    x: XAxis
    total_points: int
    downsampled: bool
    points: list[MetricPointOut]

class MetricName(BaseModel):
    name: str
    points: int

class RunConfigOut(BaseModel):
    """A run's config as it runs: the options given, the preset's values in effect (its budget and the run's
    overrides applied), and which of them differ from their defaults."""

    config: dict[str, Any] = Field(description="the training config as stored")
    defaults: dict[str, Any] = Field(description="each option's default (where it has one): the field's, or the one the "
                                                 "preset gives a run of this action space (its [run], [[run_for]])")
    preset: dict[str, Any] = Field(description="the preset in effect: env, sac, eval, budget, checkpoint_every_epochs")
    preset_defaults: dict[str, Any] = Field(description="the preset as its file gives it, before the run's budget and overrides "
                                                        "(with the overrides and budget of the preset's own run options, if any)")
    changed: list[str] = Field(description="options away from their defaults, and preset values the run overrides "
                                           "(as paths, e.g. 'demonstrations', 'sac.net_arch_pi', 'budget.total_timesteps')")
