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

from storage.job_rows import add_job
from storage.models import Job, Study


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
