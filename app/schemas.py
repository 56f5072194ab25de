"""Request and response bodies of the REST API (pydantic; they make the OpenAPI schema at /docs)."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any, Generic, TypeVar

from pydantic import BaseModel, ConfigDict, Field

from jobs.config import TrainConfig
from jobs.evaluation import EvaluationConfig
from jobs.vocabulary import DEFAULT_MAX_ATTEMPTS, GridKey, JobStatusName, StudyName, StudyPanel, StudyStatusName, Verdict, WorkerStatus, XAxis

T = TypeVar("T")

PROVENANCE = ("what ran the latest attempt: code (git commit, +dirty, or the package version), python, torch, "
              "stable-baselines3, gymnasium, pybullet, numpy, host, platform, device, torch_threads, worker; null before it ran")
Priority = Field(default=0, ge=-1000, le=1000, description="higher runs first")
MaxAttempts = Field(default=DEFAULT_MAX_ATTEMPTS, ge=1, le=10, description="attempts before the job ends failed")


class RunCreate(TrainConfig):
    """A training run: the training config (docs/TRAINING.md) plus its place in the queue."""

    priority: int = Priority
    max_attempts: int = MaxAttempts

    def train_config(self) -> dict[str, Any]:
        return self.model_dump(exclude={"priority", "max_attempts"})


class EvaluationCreate(EvaluationConfig):
    """An evaluation of the run in the path (``run_id`` may be left out; if given it must match)."""

    run_id: int | None = Field(default=None, ge=1)
    priority: int = Priority
    max_attempts: int = MaxAttempts

    def evaluation_config(self) -> dict[str, Any]:
        return self.model_dump(exclude={"priority", "max_attempts", "run_id"})


class SweepCreate(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    name: str | None = Field(default=None, max_length=200)
    base: dict[str, Any] = Field(description="training config keys shared by every run (action_space, preset, ...)")
    grid: dict[GridKey, Annotated[list[Any], Field(max_length=1000)]] = Field(
        description="per key, the values to combine, e.g. {\"action_space\": [...], \"clearance_mm\": [2, 0.5], \"seed\": [0, 1]}",
        min_length=1, max_length=8,
    )
    priority: int = Priority
    max_attempts: int = MaxAttempts


class StudyCreate(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    study: StudyName = Field(description="a built-in definition (jobs/studies/<name>.toml; GET /api/meta lists them)")
    name: str | None = Field(default=None, max_length=200)
    overrides: dict[str, Any] = Field(
        default_factory=dict,
        description="changes to the definition, merged table by table (null removes a key): e.g. "
                    "{\"grid\": {\"seed\": [0]}, \"run\": {\"total_timesteps\": 5000}, \"evaluations\": {\"transfer\": null}}",
    )
    priority: int = Priority


class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


class RunOut(_Out):
    id: int
    name: str
    status: JobStatusName
    config: dict[str, Any]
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


class Page(BaseModel, Generic[T]):
    items: list[T]
    total: int
    limit: int
    offset: int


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


class SweepOut(BaseModel):
    id: int
    name: str | None
    base: dict[str, Any]
    grid: dict[str, list[Any]]
    created_at: dt.datetime
    run_ids: list[int]
    status_counts: dict[str, int]


class StudyOut(BaseModel):
    id: int
    name: str | None
    definition: str
    spec: dict[str, Any] = Field(description="the definition as resolved and validated, overrides applied")
    created_at: dt.datetime
    cancelled_at: dt.datetime | None
    status: StudyStatusName = Field(description="queued, running, finished (every job finished) or cancelled")
    runs: dict[str, int] = Field(description="training runs per status")
    evaluations: dict[str, int] = Field(description="evaluations queued so far, per status")
    evaluations_planned: int = Field(description="evaluations the study queues in all: one per run and evaluation that applies to it, none for a run that failed or was cancelled")
    run_ids: list[int]
    evaluation_ids: list[int]
    jobs_total: int
    jobs_finished: int
    progress: float = Field(description="0-1 over every planned job, each job's own progress counted")


class StudyClaim(BaseModel):
    claim: str
    verdict: Verdict
    why: str = Field(description="the numbers that decided the verdict")
    status: dict[str, str] | None = Field(None, description="learning: per action space converged / not converged / undecided")
    probability_of_improvement: dict[str, dict[str, Any]] | None = Field(
        None, description="pairwise claims: P(a run of the first scores higher than one of the second) over runs, with its interval")


class StudyPanelOut(BaseModel):
    panel: StudyPanel
    title: str
    claim: str = Field(description="the paper's claims for the panel, in words")
    verdict: Verdict = Field(description="pending if any claim is, else refuted if any is, else inconclusive if any is, else reproduced")
    claims: list[StudyClaim]
    missing: list[str] = Field(description="the jobs the panel still waits for")
    data: dict[str, Any]
    csv_url: str
    note: str | None = None


class StudyReport(BaseModel):
    study: StudyOut
    panels: dict[StudyPanel, StudyPanelOut]
    provenance: dict[str, Any] = Field(description="code versions (with job counts), library versions and hosts of the jobs that ran")
    generated_at: dt.datetime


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


class ErrorOut(BaseModel):
    """The body of every error but 422: what went wrong, in words."""

    detail: str


class ValidationErrorItem(BaseModel):
    type: str
    loc: list[str | int]
    msg: str
    input: Any = None


class ValidationErrorOut(BaseModel):
    """The body of every 422 (FastAPI's shape): one item per problem, naming the field (``loc``)."""

    detail: list[ValidationErrorItem]
    message: str | None = Field(None, description="all problems in one line, where the config's validation made them")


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
    studies: list[dict[str, Any]] = Field(description="the built-in study definitions: name, description, preset, runs, evaluation jobs and episodes")
    study_panels: list[str]
    run_defaults: dict[str, Any] = Field(
        default_factory=dict, description="each training-config field's default (TrainConfig), for the UI's run form; "
                                          "required fields (action_space, clearance_mm, seed) have none")


class RunConfigOut(BaseModel):
    """A run's config as it runs: the options given, the preset's values in effect (its budget and the run's
    overrides applied), and which of them differ from their defaults."""

    config: dict[str, Any] = Field(description="the training config as stored")
    defaults: dict[str, Any] = Field(description="each option's default (where it has one)")
    preset: dict[str, Any] = Field(description="the preset in effect: env, sac, eval, budget, checkpoint_every_epochs")
    preset_defaults: dict[str, Any] = Field(description="the preset as its file gives it, before the run's budget and overrides")
    changed: list[str] = Field(description="options away from their defaults, and preset values the run overrides "
                                           "(as paths, e.g. 'demonstrations', 'sac.net_arch_pi', 'budget.total_timesteps')")

