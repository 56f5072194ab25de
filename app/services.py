"""What the routes do, on top of the storage layer. No HTTP here (routes map the exceptions to statuses);
no torch or SB3 (the API process stays small)."""

from __future__ import annotations

import csv
import math
import io
import itertools
import threading
from collections import OrderedDict
from typing import Any, Callable, Iterator

import numpy as np
import orjson
from sqlalchemy import and_, asc, delete, desc, func, select
from sqlalchemy.exc import IntegrityError

from app.schemas import RunOut
from envs.recording import EpisodeRecording
from storage import idempotency, queue
from storage.idempotency import KeyClaim
from storage.idempotency import record as record_key
from storage.artifacts import LocalArtifactStore, evaluation_prefix, run_prefix
from storage.db import Database
from storage.queue import current_jobs_revision, jobs_revision
from storage.models import Artifact, EvaluationEpisode, Job, MetricPoint, RecordedEpisode, Sweep, Worker, utcnow
from jobs.config import run_name
from jobs.enqueue import InvalidJobConfig, enqueue_evaluation, enqueue_training, validate_train_config

RUN_SORT_KEYS = ("id", "created_at", "started_at", "finished_at", "status", "action_space", "clearance_mm", "seed",
                 "preset", "latest_success_rate", "timesteps_done")
GRID_KEYS = ("action_space", "clearance_mm", "seed", "preset", "initial_offset", "disturbance_n", "peg_offset_mm",
             "cartesian_orientation", "joint_target", "demonstrations",
             "curriculum")
X_AXES = ("env_steps", "epoch")
MODEL_KEYS = {"final": "model.zip", "latest": "checkpoints/latest/model.zip", "best": "checkpoints/best/model.zip"}
PAGE_CACHE_SIZE = 64  # runs pages (queries) kept per API process
CURVE_CACHE_SIZE = 512  # metric series bodies (about 30 kB each at 500 points) and name lists


def run_out(job: Job) -> RunOut:
    end = job.finished_at or (utcnow() if job.status == "running" else None)
    return RunOut.model_validate(
        {
            **{k: getattr(job, k) for k in RunOut.model_fields if hasattr(job, k) and k not in ("name", "duration_s", "progress")},
            "name": run_name(job),
            "progress": job.progress,
            "duration_s": (end - job.started_at).total_seconds() if job.started_at and end else None,
        }
    )


class NotFound(LookupError):
    pass


class Conflict(RuntimeError):
    pass


class BadRequest(ValueError):
    """Input that passed the schema but not the data (422 with ``loc``)."""

    def __init__(self, loc: list, msg: str, value: Any = None) -> None:
        super().__init__(msg)
        self.loc, self.msg, self.value = loc, msg, value


def _sort_key(sort: str) -> str:
    key = sort.lstrip("-")
    if key not in RUN_SORT_KEYS:
        raise BadRequest(["query", "sort"], f"sort must be one of {list(RUN_SORT_KEYS)}, optionally prefixed by '-' (got {sort!r})", sort)
    return key


def _csv_chunks(header: list[str], rows, chunk: int = 5000) -> Iterator[str]:
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(header)
    for start in range(0, len(rows), chunk):
        writer.writerows(rows[start : start + chunk])
        yield buf.getvalue()
        buf.seek(0)
        buf.truncate()
    yield buf.getvalue()


class Services:
    def __init__(self, db: Database, store: LocalArtifactStore, *, max_sweep_runs: int, worker_alive_s: float) -> None:
        self.db = db
        self.store = store
        self.max_sweep_runs = max_sweep_runs
        self.worker_alive_s = worker_alive_s
        self._curve_cache: OrderedDict[tuple, Any] = OrderedDict()
        self._page_cache: OrderedDict[tuple, tuple] = OrderedDict()  # runs pages, see runs_page
        self._cache_lock = threading.Lock()
        self._viser_lock = threading.Lock()

    # --- runs ------------------------------------------------------------------------------------

    def create_run(self, config: dict[str, Any], *, priority: int, max_attempts: int, sweep_id: int | None = None,
                   idempotency: KeyClaim | None = None) -> Job:
        return enqueue_training(self.db, config, priority=priority, max_attempts=max_attempts, sweep_id=sweep_id,
                                idempotency=idempotency)

    # --- idempotent creates ----------------------------------------------------------------------

    def idempotent(self, scope: str, key: str | None, request: Any, create: Callable[[KeyClaim | None], dict],
                   replay: Callable[[int], dict]) -> dict:
        """Run ``create`` (which records the key in its own transaction) once per (scope, key); a retry with the
        same request gets the first response (``replay(resource_id)`` if it was never stored), one with another
        request a 422 naming the header. Without a key: just ``create(None)``."""
        if key is None:
            return create(None)
        claim = KeyClaim(scope=scope, key=key, request_hash=idempotency.fingerprint(request))
        existing = idempotency.find(self.db, scope, key)
        if existing is None:
            try:
                response = create(claim)
            except IntegrityError:  # a concurrent request with this key committed first: answer like a retry
                existing = idempotency.find(self.db, scope, key)
                if existing is None:
                    raise
            else:
                idempotency.save_response(self.db, claim, response)
                return response
        if existing.request_hash != claim.request_hash:
            raise BadRequest(["header", "Idempotency-Key"],
                             f"Idempotency-Key {key!r} was already used with another request (kept "
                             f"{idempotency.KEY_TTL.total_seconds() / 3600:g} h from its first use); send a new key for a new request", key)
        return existing.response if existing.response is not None else replay(existing.resource_id)

    def get_job(self, job_id: int, kind: str) -> Job:
        with self.db.read() as s:
            job = s.get(Job, job_id)
        if job is None or job.kind != kind:
            raise NotFound(f"no {'run' if kind == 'train' else 'evaluation'} with id {job_id}")
        return job

    def list_runs(self, *, status=None, action_space=None, clearance_mm=None, preset=None, sweep_id=None,
                  sort="-id", limit=50, offset=0) -> tuple[list[Job], int]:
        with self.db.read() as s:
            return self._runs(s, status=status, action_space=action_space, clearance_mm=clearance_mm, preset=preset,
                              sweep_id=sweep_id, sort=sort, limit=limit, offset=offset)

    @staticmethod
    def _runs(s, *, status, action_space, clearance_mm, preset, sweep_id, sort, limit, offset) -> tuple[list[Job], int]:
        where = [Job.kind == "train"]
        for column, value in ((Job.status, status), (Job.action_space, action_space), (Job.preset, preset)):
            if value:
                where.append(column.in_(value))
        if clearance_mm:
            where.append(Job.clearance_mm.in_(clearance_mm))
        if sweep_id is not None:
            where.append(Job.sweep_id == sweep_id)
        key = _sort_key(sort)
        column = getattr(Job, key)
        order = desc(column) if sort.startswith("-") else asc(column)
        total = s.scalar(select(func.count()).select_from(Job).where(and_(*where)))
        tie = () if key == "id" else (desc(Job.id),)  # a stable order for pages
        rows = s.scalars(select(Job).where(and_(*where)).order_by(order, *tie).limit(limit).offset(offset)).all()
        return list(rows), int(total)

    # The runs page and the metric series are what the UI polls and what scripts fetch in loops, so both are
    # cached per API process. Each has a fast path (``cached_*``: one primary-key row read and a dictionary
    # lookup, cheap enough for the event loop) that returns the body, or None on a miss, with the version it
    # saw; and a full path (``runs_page`` / ``metric_series_json``, for the thread pool) that computes the
    # body and fills the cache. The routes let concurrent misses of one (query, version) share one computation.

    @staticmethod
    def _page_key(query: dict) -> tuple:
        _sort_key(query["sort"])  # a bad sort is a 422 before anything is read
        return ("runs",) + tuple(tuple(v) if isinstance(v, list) else v for v in query.values())

    def cached_runs_page(self, **query) -> tuple[bytes | None, tuple]:
        """(``runs_page``'s body if the cache holds it for the jobs table's current revision, else None;
        the cache key with that revision)."""
        key = self._page_key(query)
        revision = current_jobs_revision(self.db)
        with self._cache_lock:
            hit = self._page_cache.get(key)
            if hit is not None:
                self._page_cache.move_to_end(key)  # least recently used goes first
        body = self._render_page(hit, query) if hit is not None and hit[0] == revision else None
        return body, key + (revision,)

    def runs_page(self, **query) -> bytes:
        """The JSON body of ``GET /api/runs`` (the filters of ``list_runs``). Cached per query; an entry is
        valid while the jobs table's revision (a counter that database triggers bump on every insert, update
        and delete of a job, migration 0003) has not moved, so a page is never older than the revision read
        at the start of its request. Only ``duration_s`` of running runs depends on the clock: it is filled
        in per request."""
        key = self._page_key(query)
        with self.db.read() as s:
            revision = jobs_revision(s)  # first: the rows read below are at least this new
            rows, total = self._runs(s, **query)
        items = [run_out(r).model_dump(mode="json") for r in rows]
        running = [(i, r.started_at) for i, r in enumerate(rows) if r.status == "running" and r.started_at]
        hit = (revision, items, running, total)
        with self._cache_lock:
            self._page_cache[key] = hit
            self._page_cache.move_to_end(key)
            while len(self._page_cache) > PAGE_CACHE_SIZE:
                self._page_cache.popitem(last=False)
        return self._render_page(hit, query)

    @staticmethod
    def _render_page(hit: tuple, query: dict) -> bytes:
        _, items, running, total = hit
        if running:
            now = utcnow()
            items = list(items)  # the cached items stay as they are
            for i, started_at in running:
                items[i] = {**items[i], "duration_s": (now - started_at).total_seconds()}
        return orjson.dumps({"items": items, "total": total, "limit": query["limit"], "offset": query["offset"]})

    def cancel(self, job_id: int, kind: str) -> Job:
        self.get_job(job_id, kind)
        try:
            queue.cancel(self.db, job_id)
        except queue.JobFinished as exc:
            raise Conflict(str(exc)) from None
        return self.get_job(job_id, kind)

    def delete_run(self, run_id: int) -> None:
        run = self.get_job(run_id, "train")
        if run.status not in ("succeeded", "failed", "cancelled"):
            raise Conflict(f"run {run_id} is {run.status}: cancel it and wait for it to end before deleting it")
        with self.db.read() as s:
            evals = s.scalars(select(Job).where(Job.run_id == run_id)).all()
        busy = [e.id for e in evals if e.status in UNFINISHED]
        if busy:
            raise Conflict(f"run {run_id} has unfinished evaluations {busy}: cancel them first")
        with self.db.transaction() as s:
            evaluation_ids = results.delete_run(s, run_id)
        for evaluation_id in evaluation_ids:
            self.store.delete_prefix(evaluation_prefix(evaluation_id))
        self.store.delete_prefix(run_prefix(run_id))

    def model_key(self, run_id: int, checkpoint: str) -> str:
        self.get_job(run_id, "train")
        key = f"{run_prefix(run_id)}/{MODEL_KEYS[checkpoint]}"
        if not self.store.exists(key):
            raise NotFound(f"run {run_id} has no {checkpoint} model yet")
        return key

    # --- metrics ---------------------------------------------------------------------------------

    def metric_names(self, run_id: int, run: Job | None = None) -> list[dict]:
        """The run's series and their point counts (a scan of its points: cached per run state, see below)."""
        run = run or self.get_job(run_id, "train")
        key = ("names", run_id, run.updated_at)
        with self._cache_lock:
            if key in self._curve_cache:
                return self._curve_cache[key]
        with self.db.read() as s:
            rows = s.execute(
                select(MetricPoint.name, func.count()).where(MetricPoint.job_id == run_id).group_by(MetricPoint.name)
            ).all()
        out = [{"name": n, "points": c} for n, c in sorted(rows)]
        self._remember(key, out)
        return out

    def _remember(self, key, value) -> None:
        with self._cache_lock:
            self._curve_cache[key] = value
            while len(self._curve_cache) > CURVE_CACHE_SIZE:
                self._curve_cache.popitem(last=False)

    def resolve_metric(self, run_id: int, name: str, run: Job | None = None) -> str:
        names = [m["name"] for m in self.metric_names(run_id, run)]
        if name in names:
            return name
        matches = [n for n in names if n.split("/", 1)[-1] == name]
        if len(matches) == 1:
            return matches[0]
        if not names:
            return name  # no points yet: an empty series
        raise BadRequest(["query", "name"], f"name must be one of {names} (got {name!r})", name)

    def cached_metric_series(self, run_id: int, name: str, *, max_points: int, x: str) -> tuple[bytes | None, tuple]:
        """(``metric_series_json``'s body if the cache holds it for the run's current state, else None; the
        cache key for that state)."""
        with self.db.read_connection() as c:
            row = c.execute(select(Job.kind, Job.updated_at).where(Job.id == run_id)).first()
        key = ("series", run_id, name, max_points, x, row.updated_at if row is not None and row.kind == "train" else None)
        if key[-1] is None:
            return None, key  # the full path answers 404
        with self._cache_lock:
            body = self._curve_cache.get(key)
            if body is not None:
                self._curve_cache.move_to_end(key)
        return body, key

    def metric_series_json(self, run_id: int, name: str, *, max_points: int, x: str) -> bytes:
        """The series (JSON body) downsampled on the server: the x range cut into ``max_points`` buckets; per
        bucket the last point (x and value) and the min and max of its values, so peaks survive."""
        run = self.get_job(run_id, "train")
        # Every write of points also bumps the run's updated_at (the metric sink writes both in one
        # transaction), so (run, updated_at) identifies the series' content: a cache hit costs one row read.
        key = ("series", run_id, name, max_points, x, run.updated_at)
        with self._cache_lock:
            if key in self._curve_cache:
                self._curve_cache.move_to_end(key)
                return self._curve_cache[key]
        xcol = getattr(MetricPoint, x)
        # A full series name needs no look-up of the run's names (a scan of all its points, 9 ms at 100k,
        # after every write); a short name ("success_rate") or an unknown one does.
        resolved = name if self._has_series(run_id, name) else self.resolve_metric(run_id, name, run)
        base = and_(MetricPoint.job_id == run_id, MetricPoint.name == resolved)
        with self.db.read() as s:  # the count, the range and the points from one snapshot
            n, lo, hi = s.execute(select(func.count(), func.min(xcol), func.max(xcol)).where(base)).one()
            if n <= max_points:
                rows = s.execute(select(xcol, MetricPoint.value).where(base).order_by(xcol, MetricPoint.id)).all()
                points = [{"x": int(r[0]), "value": r[1], "min": r[1], "max": r[1]} for r in rows]
            else:
                points = self._bucketed(s, base, xcol, lo, hi, max_points)
        body = orjson.dumps({"run_id": run_id, "name": resolved, "x": x, "total_points": n, "points": points,
                             "downsampled": n > max_points})
        self._remember(key, body)
        return body

    def _has_series(self, run_id: int, name: str) -> bool:
        with self.db.read() as s:
            return s.scalar(select(MetricPoint.id).where(MetricPoint.job_id == run_id, MetricPoint.name == name).limit(1)) is not None

    @staticmethod
    def _bucketed(s, base, xcol, lo, hi, max_points) -> list[dict]:
        # bucket = floor((x - lo) * max_points / (hi - lo + 1)): integer arithmetic, the same on SQLite and PostgreSQL.
        span = int(hi) - int(lo) + 1
        bucket = (((xcol - int(lo)) * max_points) // span).label("bucket")
        inner = (
            select(bucket, func.max(xcol).label("x_last"), func.min(MetricPoint.value).label("vmin"),
                   func.max(MetricPoint.value).label("vmax"))
            .where(base)
            .group_by(bucket)
            .subquery()
        )
        rows = s.execute(
            select(inner.c.x_last, MetricPoint.value, inner.c.vmin, inner.c.vmax)
            .join(MetricPoint, and_(base, xcol == inner.c.x_last))
            .order_by(inner.c.x_last, MetricPoint.id)
        ).all()
        points, seen = [], set()
        for x_last, value, vmin, vmax in rows:
            if x_last in seen:  # epoch axis: several points can share an x; keep the last one stored
                points[-1]["value"] = value
                continue
            seen.add(x_last)
            points.append({"x": int(x_last), "value": value, "min": vmin, "max": vmax})
        return points

    def metric_csv(self, run_id: int, name: str | None) -> Iterator[str]:
        """The full series (all of a run's series without ``name``) as CSV chunks. Checks and the query run
        now, before the response starts: an error must still become its status code."""
        self.get_job(run_id, "train")
        where = [MetricPoint.job_id == run_id]
        if name:
            where.append(MetricPoint.name == self.resolve_metric(run_id, name))
        with self.db.read() as s:
            rows = s.execute(
                select(MetricPoint.name, MetricPoint.env_steps, MetricPoint.epoch, MetricPoint.wall_time_s, MetricPoint.value)
                .where(*where).order_by(MetricPoint.name, MetricPoint.env_steps)
            ).all()
        return _csv_chunks(["name", "env_steps", "epoch", "wall_time_s", "value"], rows)

    # --- evaluations and episodes ----------------------------------------------------------------

    def create_evaluation(self, run_id: int, body: dict[str, Any], *, priority: int, max_attempts: int,
                          idempotency: KeyClaim | None = None) -> Job:
        self.get_job(run_id, "train")
        return enqueue_evaluation(self.db, {**body, "run_id": run_id}, priority=priority, max_attempts=max_attempts,
                                  idempotency=idempotency)

    def list_evaluations(self, run_id: int) -> list[Job]:
        self.get_job(run_id, "train")
        with self.db.read() as s:
            return list(s.scalars(select(Job).where(Job.kind == "evaluate", Job.run_id == run_id).order_by(Job.id)))

    def evaluation_episodes(self, evaluation_id: int) -> list[EvaluationEpisode]:
        with self.db.read() as s:
            return list(s.scalars(select(EvaluationEpisode).where(EvaluationEpisode.job_id == evaluation_id)
                                  .order_by(EvaluationEpisode.setting, EvaluationEpisode.episode)))

    def list_episodes(self, run_id: int) -> list[RecordedEpisode]:
        self.get_job(run_id, "train")
        with self.db.read() as s:
            return list(s.scalars(select(RecordedEpisode).where(RecordedEpisode.run_id == run_id).order_by(RecordedEpisode.id)))

    def get_episode_row(self, episode_id: int) -> RecordedEpisode:
        with self.db.read() as s:
            ep = s.get(RecordedEpisode, episode_id)
        if ep is None:
            raise NotFound(f"no episode with id {episode_id}")
        return ep

    def episode_viser(self, episode_id: int) -> bytes:
        """The episode's `.viser` recording: made on the first request, then kept in the artifact store."""
        ep = self.get_episode_row(episode_id)
        key = f"{ep.artifact_key}.viser"  # beside the recording: deleted with it (SQLite may reuse a deleted id)
        if self.store.exists(key):
            return self.store.get_bytes(key)
        with self._viser_lock:
            if self.store.exists(key):
                return self.store.get_bytes(key)
            from replay.scene import export_viser  # viser and the meshes load on the first replay only

            _, data = self.get_episode(ep.id)
            out = export_viser(EpisodeRecording.from_bytes(data))
            self.store.put_bytes(key, out)
            return out

    def get_episode(self, episode_id: int) -> tuple[RecordedEpisode, bytes]:
        ep = self.get_episode_row(episode_id)
        if not self.store.exists(ep.artifact_key):
            raise NotFound(f"episode {episode_id}'s recording is missing from the artifact store")
        return ep, self.store.get_bytes(ep.artifact_key)

    # --- sweeps ----------------------------------------------------------------------------------

    def create_sweep(self, base: dict[str, Any], grid: dict[str, list], *, name: str | None, priority: int,
                     max_attempts: int, idempotency: KeyClaim | None = None) -> tuple[Sweep, list[int]]:
        for key, values in grid.items():
            if key not in GRID_KEYS:
                raise BadRequest(["body", "grid", key], f"grid keys must be among {list(GRID_KEYS)} (got {key!r})", key)
            if not values:
                raise BadRequest(["body", "grid", key], "each grid key needs at least one value", values)
            if key in base:
                raise BadRequest(["body", "grid", key], f"{key!r} is both in base and in grid: give it in one of them", key)
        size = math.prod(len(v) for v in grid.values())  # exact integers: numpy's int64 product can wrap
        if size > self.max_sweep_runs:
            raise BadRequest(["body", "grid"], f"the grid makes {size} runs; at most {self.max_sweep_runs} are allowed (DUALARM_MAX_SWEEP_RUNS)", size)
        keys = list(grid)
        configs = [{**base, **dict(zip(keys, combo))} for combo in itertools.product(*(grid[k] for k in keys))]
        validated = []
        for i, cfg in enumerate(configs):  # all or nothing: validate every run before queueing any
            try:
                validated.append(validate_train_config(cfg))
            except InvalidJobConfig as exc:
                raise InvalidJobConfig(f"sweep run {i} ({dict(zip(keys, (cfg[k] for k in keys)))}): {exc}", exc.errors) from None
        with self.db.transaction() as s:
            sweep = Sweep(name=name, base=base, grid=grid)
            s.add(sweep)
            s.flush()
            sweep_id = sweep.id
            if idempotency is not None:
                record_key(s, idempotency, sweep_id)  # the runs follow: a retry of a sweep cut short returns it as it is
        ids = [self.create_run(c, priority=priority, max_attempts=max_attempts, sweep_id=sweep_id).id for c in validated]
        return self.get_sweep(sweep_id), ids

    def get_sweep(self, sweep_id: int) -> Sweep:
        with self.db.read() as s:
            sweep = s.get(Sweep, sweep_id)
        if sweep is None:
            raise NotFound(f"no sweep with id {sweep_id}")
        return sweep

    def sweep_curves(self, sweep_id: int, name: str, *, x: str, points: int) -> dict:
        """Curves grouped by every grid key except seed: per group the mean and std over its runs (seeds) on a
        common x-axis (each run's series linearly interpolated onto it, only where the run has reached)."""
        sweep = self.get_sweep(sweep_id)
        runs, _ = self.list_runs(sweep_id=sweep_id, sort="id", limit=10_000)
        group_keys = [k for k in sweep.grid if k != "seed"]
        groups: dict[tuple, list[Job]] = {}
        for run in runs:
            groups.setdefault(tuple(run.config.get(k) for k in group_keys), []).append(run)
        series = {}
        for run in runs:
            try:
                metric = self.resolve_metric(run.id, name)
            except BadRequest:  # a run that has points, but none of this series yet: an empty series
                series[run.id] = (np.zeros(0), np.zeros(0))
                continue
            with self.db.read() as s:
                rows = s.execute(select(getattr(MetricPoint, x), MetricPoint.value)
                                 .where(MetricPoint.job_id == run.id, MetricPoint.name == metric)
                                 .order_by(getattr(MetricPoint, x))).all()
            series[run.id] = (np.array([r[0] for r in rows], float), np.array([r[1] for r in rows], float))
        out = []
        for key, members in groups.items():
            top = max((series[r.id][0][-1] for r in members if len(series[r.id][0])), default=0.0)
            grid_x = np.linspace(0.0, top, points) if top > 0 else np.zeros(0)
            means, stds, counts = [], [], []
            for gx in grid_x:
                vals = [float(np.interp(gx, *series[r.id])) for r in members
                        if len(series[r.id][0]) and series[r.id][0][0] <= gx <= series[r.id][0][-1]]
                counts.append(len(vals))
                means.append(float(np.mean(vals)) if vals else None)
                stds.append(float(np.std(vals)) if vals else None)
            out.append({"group": dict(zip(group_keys, key)), "run_ids": [r.id for r in members], "x": grid_x.tolist(),
                        "mean": means, "std": stds, "n": counts})
        return {"sweep_id": sweep_id, "name": name, "x_axis": x, "group_keys": group_keys, "groups": out}

    # --- workers and health ----------------------------------------------------------------------

    def list_workers(self) -> list[Worker]:
        with self.db.read() as s:
            return list(s.scalars(select(Worker).order_by(Worker.started_at)))

    def worker_alive(self, w: Worker) -> bool:
        return w.status != "stopped" and (utcnow() - w.heartbeat_at).total_seconds() <= self.worker_alive_s

    def health(self) -> dict:
        try:
            with self.db.read_connection() as c:  # Core, not a session: health is polled
                beats = c.execute(select(Worker.status, Worker.heartbeat_at)).all()
        except Exception as exc:  # noqa: BLE001 - health reports, it does not raise
            return {"status": "error", "database": f"unreachable: {type(exc).__name__}", "workers_alive": 0}
        alive = sum(self.worker_alive(w) for w in beats)
        return {"status": "ok", "database": "ok", "backend": self.db.backend, "workers_alive": alive}
