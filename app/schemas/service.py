"""The service itself: workers, health, the names it takes (/api/meta)."""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import BaseModel, Field

from app.schemas.common import _Out
from jobs.vocabulary import WorkerStatus


class WorkerOut(_Out):
    id: str
    hostname: str
    pid: int
    device: str
    status: WorkerStatus
    current_job_id: int | None
    started_at: dt.datetime
    heartbeat_at: dt.datetime
    alive: bool
    slurm_job_id: str | None = Field(default=None, description="the worker's Slurm job (<array id>_<task>) where it runs as one")
    slurm_node: str | None = Field(default=None, description="the Slurm node it runs on, where it runs as a Slurm job")

class Health(BaseModel):
    status: str
    database: str
    backend: str | None = None
    workers_alive: int

class Meta(BaseModel):
    """The closed sets of names the API takes (the UI's forms and filters read them from here)."""

    action_spaces: list[str]
    presets: list[str]
    statuses: list[str]
    unfinished_statuses: list[str] = Field(description="the statuses a job can still leave (it may be cancelled)")
    evaluation_kinds: list[str]
    model_choices: list[str]
    checkpoints: list[str]
    x_axes: list[str]
    run_sort_columns: list[str]
    grid_keys: list[str]
    cartesian_orientations: list[str]
    joint_targets: list[str]
    curricula: list[str]
    init_models: list[str]
    studies: list[dict[str, Any]] = Field(description="the built-in study definitions: name, description, preset, runs, evaluation jobs and episodes")
    study_panels: list[str]
    run_defaults: dict[str, Any] = Field(
        default_factory=dict, description="each training-config field's default (TrainConfig), for the UI's run form; "
                                          "required fields (action_space, clearance_mm, seed) have none")
    preset_run_options: dict[str, dict[str, dict[str, Any]]] = Field(
        default_factory=dict, description="per preset and action space, the run options the preset gives a run that does "
                                          "not set them itself (jobs/presets/<name>.toml [run], [[run_for]]; {} for none)")
