"""A bundle's rows: a study's or some runs' records, read out of one database and added to another.

``dump`` reads the rows of a study's jobs, or of some runs and their evaluations, as plain JSON-ready dicts
(ids as in this database). ``load`` adds such rows to a database, in the caller's transaction, with new ids
(every reference between them follows: an evaluation's run, an episode's recording, a file's key through
``jobs.artifacts.rekey``) and records the import (``Import``), once per bundle id. The files travel beside the
rows (``app.services.bundles``).

A finished job (succeeded, failed, cancelled) travels with its data: result, metric points, episodes,
recordings, files. A job that had not finished (queued, or running where it was exported) travels as its
request only: ``load`` queues it from the start (or, with ``unfinished="cancel"``, adds it cancelled and
the study with it, so that the import starts no work), its partial data left behind.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from typing import Any

from sqlalchemy import insert, select
from sqlalchemy.orm import Session

from jobs.artifacts import rekey
from jobs.config import RUN_IDENTITY
from jobs.vocabulary import FINISHED, ImportUnfinished, JobStatus
from storage.job_rows import add_job
from storage.models import Artifact, EvaluationEpisode, Import, Job, MetricPoint, RecordedEpisode, Study, UTCDateTime

# A finished job's state, copied as it was; a job that had not finished starts again from add_job's defaults.
FINISHED_STATE = ("status", "attempts", "error", "result", "provenance", "timesteps_done", "latest_success_rate",
                  "started_at", "finished_at", "updated_at")


@dataclasses.dataclass
class Records:
    study: dict[str, Any] | None
    jobs: list[dict[str, Any]]
    metric_points: list[dict[str, Any]]
    evaluation_episodes: list[dict[str, Any]]
    recorded_episodes: list[dict[str, Any]]
    artifacts: list[dict[str, Any]]

    TABLES = ("jobs", "metric_points", "evaluation_episodes", "recorded_episodes", "artifacts")

    def counts(self) -> dict[str, int]:
        return {"study": int(self.study is not None), **{t: len(getattr(self, t)) for t in self.TABLES}}


class AlreadyImported(Exception):
    def __init__(self, row: Import) -> None:
        super().__init__(f"bundle {row.bundle_id} was imported already (import {row.id})")
        self.row = row


def _plain(value: Any) -> Any:
    return value.isoformat() if isinstance(value, dt.datetime) else value


def _row(obj) -> dict[str, Any]:
    return {c.key: _plain(getattr(obj, c.key)) for c in obj.__table__.columns}


def _times(model, row: dict[str, Any]) -> dict[str, Any]:
    """``row`` with its timestamp columns read back as datetimes, without its id (this database gives one)."""
    out = {k: v for k, v in row.items() if k != "id"}
    for c in model.__table__.columns:
        if isinstance(out.get(c.key), str) and isinstance(c.type, UTCDateTime):
            out[c.key] = dt.datetime.fromisoformat(out[c.key])
    return out


def dump(s: Session, *, study_id: int | None = None, run_ids: list[int] | None = None) -> Records:
    """The rows of study ``study_id`` and all its jobs, or of the runs ``run_ids`` and every evaluation of
    them (the caller has checked that they exist)."""
    study = s.get(Study, study_id) if study_id is not None else None
    if study is not None:
        jobs = list(s.scalars(select(Job).where(Job.study_id == study_id).order_by(Job.id)))
    else:
        jobs = list(s.scalars(select(Job).where(Job.id.in_(run_ids or []) | Job.run_id.in_(run_ids or [])).order_by(Job.id)))
    done = [j.id for j in jobs if j.status in FINISHED]
    done_evals = [j.id for j in jobs if j.status in FINISHED and j.kind == "evaluate"]

    def rows(model, column, ids, *order):
        return [_row(r) for r in s.scalars(select(model).where(column.in_(ids)).order_by(*order))] if ids else []

    return Records(
        study=_row(study) if study is not None else None,
        jobs=[_row(j) for j in jobs],
        metric_points=rows(MetricPoint, MetricPoint.job_id, done, MetricPoint.job_id, MetricPoint.name, MetricPoint.env_steps),
        evaluation_episodes=rows(EvaluationEpisode, EvaluationEpisode.job_id, done_evals, EvaluationEpisode.id),
        recorded_episodes=rows(RecordedEpisode, RecordedEpisode.job_id, done_evals, RecordedEpisode.id),
        artifacts=rows(Artifact, Artifact.job_id, done, Artifact.id),
    )


def check_references(records: Records) -> None:
    """ValueError naming the row where the records point outside themselves (a bundle written by hand or cut)."""
    ids = {j["id"]: j for j in records.jobs}
    for j in records.jobs:
        if j["kind"] == "evaluate" and (j["run_id"] not in ids or ids[j["run_id"]]["kind"] != "train"):
            raise ValueError(f"jobs: evaluation {j['id']} is of run {j['run_id']}, which is not a run of the bundle")
    done = {i for i, j in ids.items() if j["status"] in FINISHED}
    recorded = {r["id"] for r in records.recorded_episodes}
    for table in ("metric_points", "evaluation_episodes", "recorded_episodes", "artifacts"):
        for r in getattr(records, table):
            if r["job_id"] not in done:
                raise ValueError(f"{table}: row {r.get('id')} belongs to job {r['job_id']}, not a finished job of the bundle")
    for r in records.evaluation_episodes:
        if r.get("recorded_episode_id") is not None and r["recorded_episode_id"] not in recorded:
            raise ValueError(f"evaluation_episodes: row {r.get('id')} names recorded episode {r['recorded_episode_id']}, "
                             "which is not in the bundle")


def load(s: Session, records: Records, *, bundle_id: str, source: dict[str, Any], summary: dict[str, Any],
         now: dt.datetime, unfinished: ImportUnfinished = "queue") -> Import:
    """Add ``records`` to this database with new ids (``check_references`` first) and record the import;
    ``AlreadyImported`` if bundle ``bundle_id`` was imported before. The unfinished jobs are queued again, or
    with ``unfinished="cancel"`` added cancelled (and a study that had any is cancelled too: nothing more is
    queued for it). The caller's transaction holds it all."""
    earlier = s.scalars(select(Import).where(Import.bundle_id == bundle_id)).first()
    if earlier is not None:
        raise AlreadyImported(earlier)
    check_references(records)
    study, study_id = None, None
    if records.study is not None:
        st = _times(Study, records.study)
        study = Study(name=st["name"], definition=st["definition"], spec=st["spec"], evaluations=st["evaluations"],
                      created_at=st["created_at"], cancelled_at=st["cancelled_at"])
        s.add(study)
        s.flush()
        study_id = study.id
    runs, evaluations, left = _load_jobs(s, records.jobs, study_id, now, unfinished)
    if unfinished == "cancel" and left and study is not None and study.cancelled_at is None:
        study.cancelled_at = now
    _load_data(s, records, runs, evaluations)
    row = Import(bundle_id=bundle_id, source=source, study_id=study_id, created_at=now,
                 job_ids={str(old): new for old, new in sorted({**runs, **evaluations}.items())},
                 summary={**summary, "unfinished": unfinished, "requeued": left if unfinished == "queue" else [],
                          "cancelled": left if unfinished == "cancel" else []})
    s.add(row)
    s.flush()
    return row


def _load_jobs(s: Session, rows: list[dict[str, Any]], study_id: int | None, now: dt.datetime,
               unfinished: ImportUnfinished) -> tuple[dict[int, int], dict[int, int], list[int]]:
    """The jobs, each through ``add_job`` (a finished one then given its state as it was): the new ids of
    the runs and of the evaluations (old -> new), and of the unfinished ones (queued again, or cancelled)."""
    runs: dict[int, int] = {}
    evaluations: dict[int, int] = {}
    left: list[int] = []
    for row in sorted(rows, key=lambda j: (j["kind"] != "train", j["id"])):  # runs first: evaluations name them
        j = _times(Job, row)
        config = dict(j["config"])
        run_id = None
        if j["kind"] == "evaluate":
            run_id = config["run_id"] = runs[j["run_id"]]
        job = add_job(s, now, j["kind"], config, priority=j["priority"], max_attempts=j["max_attempts"], run_id=run_id,
                      study_id=study_id, total_timesteps=j["total_timesteps"],
                      labels={k: j[k] for k in RUN_IDENTITY} if j["kind"] == "train" else None)
        job.created_at = j["created_at"]
        (runs if j["kind"] == "train" else evaluations)[row["id"]] = job.id
        if j["status"] in FINISHED:
            for column in FINISHED_STATE:
                setattr(job, column, j[column])
            job.available_at = j["available_at"]
            if job.result and job.result.get("model_key"):
                job.result = {**job.result, "model_key": rekey(job.result["model_key"], runs, evaluations)}
        else:
            if unfinished == "cancel":
                job.status, job.finished_at = JobStatus.CANCELLED.value, now
            left.append(job.id)
    s.flush()
    return runs, evaluations, left


def _load_data(s: Session, records: Records, runs: dict[int, int], evaluations: dict[int, int]) -> None:
    """The finished jobs' rows (points, episodes, recordings, files), under their jobs' new ids and keys."""
    jobs = {**runs, **evaluations}
    if records.metric_points:
        s.execute(insert(MetricPoint), [{**_times(MetricPoint, r), "job_id": jobs[r["job_id"]]} for r in records.metric_points])
    recorded: dict[int, int] = {}
    for r in records.recorded_episodes:
        row = {**_times(RecordedEpisode, r), "job_id": jobs[r["job_id"]], "run_id": runs[r["run_id"]],
               "artifact_key": rekey(r["artifact_key"], runs, evaluations)}
        recorded[r["id"]] = s.execute(insert(RecordedEpisode).values(row).returning(RecordedEpisode.id)).scalar_one()
    if records.evaluation_episodes:
        s.execute(insert(EvaluationEpisode), [
            {**_times(EvaluationEpisode, r), "job_id": jobs[r["job_id"]],
             "recorded_episode_id": recorded.get(r.get("recorded_episode_id"))} for r in records.evaluation_episodes])
    for r in records.artifacts:
        a = _times(Artifact, r)
        s.add(Artifact(job_id=jobs[a["job_id"]], kind=a["kind"], key=rekey(a["key"], runs, evaluations),
                       size_bytes=a["size_bytes"], env_steps=a["env_steps"], created_at=a["created_at"]))
