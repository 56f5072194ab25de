"""A study's rows: the study, and the evaluations queued on one of its runs when the run succeeds.

The evaluations are queued in the transaction that marks the run succeeded (``storage.queue.complete``), so a
run of a study never ends succeeded without them, and never gets them twice. A cancelled study queues nothing
more: its row is locked by both (PostgreSQL ``FOR UPDATE``; SQLite serialises writers), so a run that succeeds
while the study is being cancelled either queues its evaluations before the cancel sees them, or sees the
cancel.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from jobs.validation import InvalidInput, validate_train_config
from jobs.vocabulary import JobStatus
from storage.job_rows import add_job
from storage.models import Job, Study

# A run another study may take as one of its own: one that has trained its whole budget or may still do so.
REUSABLE = (JobStatus.SUCCEEDED, JobStatus.RUNNING, JobStatus.QUEUED)


def create_study(s: Session, *, name: str | None, definition: str, spec: dict[str, Any], evaluations: list[dict[str, Any]]) -> Study:
    """``evaluations``: per evaluation ``{"panel", "config" (without run_id), "only", "episodes"}``, validated."""
    study = Study(name=name, definition=definition, spec=spec, evaluations=evaluations)
    s.add(study)
    s.flush()
    return study


def lock_study(s: Session, study_id: int) -> Study | None:
    return s.scalars(select(Study).where(Study.id == study_id).with_for_update()).first()


def queue_evaluations(s: Session, run_id: int, now) -> list[int]:
    """Queue the evaluations of run ``run_id``'s study that apply to it (none if it has no study or the study
    was cancelled); their ids. Call in the transaction that marks the run succeeded."""
    run = s.get(Job, run_id)
    if run is None or run.kind != "train" or run.study_id is None:
        return []
    study = lock_study(s, run.study_id)
    if study is None or study.cancelled_at is not None:
        return []
    jobs = []
    for ev in study.evaluations:
        if not all(run.config.get(k) in v for k, v in ev["only"].items()):
            continue
        jobs.append(add_job(s, now, "evaluate", {**ev["config"], "run_id": run.id}, run_id=run.id, study_id=study.id,
                            priority=run.priority + 1, max_attempts=run.max_attempts, total_timesteps=ev["episodes"]))
    return [j.id for j in jobs]


def reuse_run(s: Session, study_id: int, config: dict[str, Any], now) -> int | None:
    """Make a training run that belongs to no study and has exactly ``config`` (a validated TrainConfig's JSON)
    one of study ``study_id``'s runs instead of training it again: the furthest along of those that succeeded,
    are running or are queued (a cancel asked for rules one out), the oldest first. One that has succeeded gets
    the study's evaluations now, as it would have when it succeeded; one still unfinished gets them when it
    succeeds (``storage.queue.complete``: both lock the run's row, so exactly one of the two queues them). Its
    id, or None."""
    rows = s.scalars(select(Job).where(
        Job.kind == "train", Job.study_id.is_(None), Job.status.in_([x.value for x in REUSABLE]), Job.cancel_requested.is_(False),
        Job.action_space == config["action_space"], Job.clearance_mm == config["clearance_mm"], Job.seed == config["seed"],
        Job.preset == config["preset"],
    ).order_by(Job.id).with_for_update()).all()
    rank = {status.value: i for i, status in enumerate(REUSABLE)}
    for run in sorted(rows, key=lambda r: rank[r.status]):
        if _same_config(run.config, config):
            run.study_id = study_id
            s.flush()
            if run.status == JobStatus.SUCCEEDED:
                queue_evaluations(s, run.id, now)
            return run.id
    return None


def _same_config(stored: dict[str, Any], config: dict[str, Any]) -> bool:
    """Whether a stored run's config is ``config`` once both are read by today's code (a field added since the
    run was queued has its default in both)."""
    try:
        return validate_train_config(stored).model_dump(mode="json") == config
    except InvalidInput:
        return False  # a config today's code no longer accepts is no run of a study made today
