"""Studies: the create body, the study, its report."""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from app.schemas.common import Priority
from jobs.vocabulary import StudyName, StudyPanel, StudyStatusName, Verdict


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
    reuse_runs: bool = Field(
        default=False,
        description="take a run already queued, running or succeeded with exactly a grid point's config (and in no "
                    "study) as that point's run instead of training it again; a succeeded one gets its evaluations now",
    )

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
    judged: bool = Field(True, description="false: the claim is outside the report's scope (another clearance; its verdict "
                                           "is inconclusive and does not make the panel's)")
    status: dict[str, str] | None = Field(None, description="learning: per action space converged / not converged / undecided")
    probability_of_improvement: dict[str, dict[str, Any]] | None = Field(
        None, description="pairwise claims: P(a run of the first scores higher than one of the second) over runs, with its interval")

class StudyPanelOut(BaseModel):
    panel: StudyPanel
    title: str
    claim: str = Field(description="the paper's claims for the panel, in words")
    verdict: Verdict = Field(description="of its judged claims: pending if any is, else refuted if any is, else inconclusive if any "
                                         "is, else reproduced")
    claims: list[StudyClaim]
    missing: list[str] = Field(description="the jobs the panel still waits for")
    data: dict[str, Any]
    csv_url: str
    note: str | None = None

class StudyReport(BaseModel):
    study: StudyOut
    panels: dict[StudyPanel, StudyPanelOut]
    scope: dict[str, Any] = Field(description="clearance_mm: the clearances the report is restricted to (null: the whole study); "
                                              "run_ids: the training runs it holds")
    provenance: dict[str, Any] = Field(description="code versions (with job counts), library versions and hosts of the jobs that ran")
    generated_at: dt.datetime
