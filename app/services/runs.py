"""Training runs: create, read (one, a filtered page, cached), cancel, delete, and their model files."""

from __future__ import annotations

from typing import Any

import orjson
from sqlalchemy import and_, asc, desc, func, select

from app.schemas import RunConfigOut, RunCreate, RunOut
from app.services.cache import LruCache
from app.services.errors import Conflict, NotFound
from jobs.artifacts import evaluation_prefix, model_candidates, run_artifact_key, run_prefix
from jobs.config import RUN_IDENTITY, TrainConfig, load_preset, run_name
from storage.enqueue import check_init_source, enqueue_training
from jobs.vocabulary import FINISHED, RUN_SORT_COLUMNS, UNFINISHED, Checkpoint, JobKind, JobStatus
from jobs.validation import InvalidInput
from storage import queue, results
from storage.artifacts import LocalArtifactStore
from storage.db import Database
from storage.idempotency import KeyClaim
from storage.models import Job, utcnow
from storage.queue import current_jobs_revision, jobs_revision

PAGE_CACHE_SIZE = 64  # runs pages (queries) kept per API process


def run_out(job: Job) -> RunOut:
    end = job.finished_at or (utcnow() if job.status == JobStatus.RUNNING else None)
    return RunOut.model_validate({
        **{k: getattr(job, k) for k in RunOut.model_fields if hasattr(job, k) and k not in ("name", "duration_s", "progress")},
        "name": run_name(job),
        "progress": job.progress,
        "duration_s": (end - job.started_at).total_seconds() if job.started_at and end else None,
    })


def _sort_column(sort: str) -> str:
    column = sort.lstrip("-")
    if column not in RUN_SORT_COLUMNS:
        raise InvalidInput.one(["query", "sort"], f"sort must be one of {list(RUN_SORT_COLUMNS)}, optionally prefixed by '-' (got {sort!r})", sort)
    return column


class Jobs:
    """Reads of one job by id and kind (the runs', evaluations' and episodes' services share it)."""

    def __init__(self, db: Database) -> None:
        self.db = db

    def get(self, job_id: int, kind: JobKind) -> Job:
        with self.db.read() as s:
            job = s.get(Job, job_id)
        if job is None or job.kind != kind:
            raise NotFound(f"no {'run' if kind == 'train' else 'evaluation'} with id {job_id}")
        return job

    def cancel(self, job_id: int, kind: JobKind) -> Job:
        self.get(job_id, kind)
        try:
            queue.cancel(self.db, job_id)
        except queue.JobFinished as exc:
            raise Conflict(str(exc)) from None
        return self.get(job_id, kind)


class RunService:
    def __init__(self, db: Database, store: LocalArtifactStore, jobs: Jobs) -> None:
        self.db, self.store, self.jobs = db, store, jobs
        self._pages = LruCache(PAGE_CACHE_SIZE)

    def create(self, config: TrainConfig | dict[str, Any], *, priority: int, max_attempts: int, sweep_id: int | None = None,
               study_id: int | None = None, idempotency: KeyClaim | None = None) -> Job:
        return enqueue_training(self.db, config, priority=priority, max_attempts=max_attempts, sweep_id=sweep_id,
                                study_id=study_id, idempotency=idempotency, model_exists=self.store.exists)

    def check(self, config: TrainConfig) -> None:
        """What queueing ``config`` checks against the database (a fine-tune's source), for a sweep or a study to
        ask of every run before it creates any."""
        check_init_source(self.db, config, self.store.exists)

    def get(self, run_id: int) -> Job:
        return self.jobs.get(run_id, "train")

    def submit(self, body: RunCreate, *, idempotency: KeyClaim | None = None) -> RunOut:
        """The create route's call (``app.deps.Creates``): the body queued, answered as the public schema."""
        return run_out(self.create(body, priority=body.priority, max_attempts=body.max_attempts,
                                   idempotency=idempotency))

    def out(self, run_id: int) -> RunOut:
        """The run as the API serves it (``get`` is the row, for the other services)."""
        return run_out(self.get(run_id))

    def list(self, *, status=None, action_space=None, clearance_mm=None, preset=None, sweep_id=None,
             sort="-id", limit=50, offset=0) -> tuple[list[Job], int]:
        with self.db.read() as s:
            return self._select(s, status=status, action_space=action_space, clearance_mm=clearance_mm, preset=preset,
                                sweep_id=sweep_id, sort=sort, limit=limit, offset=offset)

    @staticmethod
    def _select(s, *, status, action_space, clearance_mm, preset, sweep_id, sort, limit, offset) -> tuple[list[Job], int]:
        where = [Job.kind == "train"]
        for column, value in ((Job.status, status), (Job.action_space, action_space), (Job.preset, preset),
                              (Job.clearance_mm, clearance_mm)):
            if value:
                where.append(column.in_(value))
        if sweep_id is not None:
            where.append(Job.sweep_id == sweep_id)
        key = _sort_column(sort)
        order = desc(getattr(Job, key)) if sort.startswith("-") else asc(getattr(Job, key))
        total = s.scalar(select(func.count()).select_from(Job).where(and_(*where)))
        tie = () if key == "id" else (desc(Job.id),)  # a stable order for pages
        rows = s.scalars(select(Job).where(and_(*where)).order_by(order, *tie).limit(limit).offset(offset)).all()
        return list(rows), int(total)

    # The runs page is what the UI polls and scripts fetch in loops: cached per API process. ``cached_page`` is
    # the fast path (one revision read and a dictionary look-up, cheap enough for the event loop) that returns the
    # body or None with the key it looked for; ``page`` computes the body (in the thread pool) and caches it.
    # An entry is valid while the jobs table's revision (a counter that triggers bump on every change of a job
    # row, migration 0003) has not moved. Only ``duration_s`` of running runs depends on the clock: it is
    # filled in per request.

    @staticmethod
    def _page_key(query: dict) -> tuple:
        _sort_column(query["sort"])  # a bad sort is a 422 before anything is read
        return ("runs",) + tuple(tuple(v) if isinstance(v, list) else v for v in query.values())

    def cached_page(self, **query) -> tuple[bytes | None, tuple]:
        key = self._page_key(query)
        revision = current_jobs_revision(self.db)
        hit = self._pages.get(key)
        return (self._render(hit, query) if hit is not None and hit[0] == revision else None), key + (revision,)

    def page(self, **query) -> bytes:
        key = self._page_key(query)
        with self.db.read() as s:
            revision = jobs_revision(s)  # first: the rows read below are at least this new
            rows, total = self._select(s, **query)
        items = [run_out(r).model_dump(mode="json") for r in rows]
        running = [(i, r.started_at) for i, r in enumerate(rows) if r.status == JobStatus.RUNNING and r.started_at]
        return self._render(self._pages.put(key, (revision, items, running, total)), query)

    @staticmethod
    def _render(hit: tuple, query: dict) -> bytes:
        _, items, running, total = hit
        if running:
            now = utcnow()
            items = list(items)  # the cached items stay as they are
            for i, started_at in running:
                items[i] = {**items[i], "duration_s": (now - started_at).total_seconds()}
        return orjson.dumps({"items": items, "total": total, "limit": query["limit"], "offset": query["offset"]})

    def cancel(self, run_id: int) -> RunOut:
        return run_out(self.jobs.cancel(run_id, "train"))

    def delete(self, run_id: int) -> None:
        """Delete a finished run with its evaluations, their rows and their files."""
        run = self.get(run_id)
        if run.status not in FINISHED:
            raise Conflict(f"run {run_id} is {run.status}: cancel it and wait for it to end before deleting it")
        with self.db.read() as s:
            busy = list(s.scalars(select(Job.id).where(Job.run_id == run_id, Job.status.in_(UNFINISHED))))
        if busy:
            raise Conflict(f"run {run_id} has unfinished evaluations {busy}: cancel them first")
        with self.db.transaction() as s:
            evaluation_ids = results.delete_run(s, run_id)
        for evaluation_id in evaluation_ids:
            self.store.delete_prefix(evaluation_prefix(evaluation_id))
        self.store.delete_prefix(run_prefix(run_id))

    def config(self, run_id: int) -> RunConfigOut:
        config = TrainConfig.model_validate(self.get(run_id).config)
        in_effect = config.resolved_preset().settings()
        preset = load_preset(config.preset)
        try:  # the preset as a run that gives nothing but its identity gets it: with its own run options' overrides and budget
            defaults = TrainConfig(action_space=config.action_space, clearance_mm=config.clearance_mm, seed=config.seed,
                                   preset=config.preset).resolved_preset().settings()
        except ValueError:  # (a preset's options that no longer make a valid run of this one: the file's values)
            defaults = preset.settings()
        # an option's default: the field's, or the one the preset gives a run of this action space (recipe.toml)
        option_defaults = {k: f.default for k, f in TrainConfig.model_fields.items() if not f.is_required() and k != "overrides"}
        option_defaults.update({k: v for k, v in preset.run_options(config.action_space).items() if k != "overrides"})
        changed = [k for k in TrainConfig.model_fields
                   if k != "overrides" and k not in RUN_IDENTITY
                   and getattr(config, k) != option_defaults[k]]
        changed += [f"{section}.{k}" for section, values in in_effect.items() if isinstance(values, dict)
                    for k, v in values.items() if defaults[section].get(k) != v]
        changed += [k for k in ("checkpoint_every_epochs",) if in_effect[k] != defaults[k]]
        return RunConfigOut(config=config.model_dump(mode="json"), defaults=option_defaults, preset=in_effect,
                            preset_defaults=defaults, changed=changed)

    def model_file(self, run_id: int, checkpoint: Checkpoint | None) -> str:
        """The artifact key of a run's model: the one asked for, or (none asked) the final model, else the
        latest checkpoint."""
        self.get(run_id)
        for which in model_candidates(checkpoint):
            key = run_artifact_key(run_id, which)
            if self.store.exists(key):
                return key
        if checkpoint == "best":
            raise NotFound(f"run {run_id} has no best model: none of its evaluations has inserted yet "
                           "(a best model is kept only from one that did)")
        raise NotFound(f"run {run_id} has no {checkpoint or 'final'} model yet"
                       + ("" if checkpoint else " and no checkpoint"))
