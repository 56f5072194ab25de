"""A run's metric series: names, the downsampled series (cached per run state), CSV."""

from __future__ import annotations

from typing import Iterator

import numpy as np
import orjson
from sqlalchemy import and_, func, select

from app.services.cache import LruCache
from app.services.curves import csv_chunks, downsample

from app.services.runs import RunService
from jobs.vocabulary import XAxis
from jobs.validation import InvalidInput
from storage.db import Database
from storage.models import Job, MetricPoint

CACHE_SIZE = 512  # series bodies (about 30 kB each at 500 points) and name lists
RAW_CACHE_SIZE = 32  # raw series (40 bytes a point: 4 MB for 100k points)


class MetricService:
    """Every write of a run's points moves its ``updated_at`` in the same transaction (``storage.results``),
    so ``(run, updated_at)`` names the content of its series and a cache check costs one row read."""

    def __init__(self, db: Database, runs: RunService) -> None:
        self.db, self.runs = db, runs
        self._cache = LruCache(CACHE_SIZE)
        self._raws = LruCache(RAW_CACHE_SIZE)

    def names(self, run_id: int, run: Job | None = None) -> list[dict]:
        """The run's series and their point counts (a scan of its points: cached per run state)."""
        run = run or self.runs.get(run_id)
        key = ("names", run_id, run.updated_at)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        with self.db.read() as s:
            rows = s.execute(select(MetricPoint.name, func.count()).where(MetricPoint.job_id == run_id)
                             .group_by(MetricPoint.name)).all()
        return self._cache.put(key, [{"name": n, "points": c} for n, c in sorted(rows)])

    def resolve(self, run_id: int, name: str, run: Job | None = None) -> str:
        """A series' full name from its full or short name (``success_rate`` for ``eval/success_rate``)."""
        names = [m["name"] for m in self.names(run_id, run)]
        if name in names:
            return name
        matches = [n for n in names if n.split("/", 1)[-1] == name]
        if len(matches) == 1:
            return matches[0]
        if not names:
            return name  # no points yet: an empty series
        raise InvalidInput.one(["query", "name"], f"name must be one of {names} (got {name!r})", name)

    def cached_series(self, run_id: int, name: str, *, max_points: int, x: XAxis) -> tuple[bytes | None, tuple]:
        """(``series_json``'s body if the cache holds it for the run's current state, else None; the cache key
        for that state). One primary-key read: cheap enough for the event loop."""
        with self.db.read_connection() as c:
            row = c.execute(select(Job.kind, Job.updated_at).where(Job.id == run_id)).first()
        key = ("series", run_id, name, max_points, x, row.updated_at if row is not None and row.kind == "train" else None)
        if key[-1] is None:
            return None, key  # the full path answers 404
        return self._cache.get(key), key

    def series_json(self, run_id: int, name: str, *, max_points: int, x: XAxis) -> bytes:
        """The series (JSON body) downsampled on the server (``curves.downsample``): the x range cut into
        ``max_points`` buckets; per bucket the last point (x and value) and the min and max of its values, so
        peaks survive. The points come from the run's raw series in memory, which a write to a running run
        extends by its new points only (``_raw``)."""
        run = self.runs.get(run_id)
        key = ("series", run_id, name, max_points, x, run.updated_at)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        # A full series name needs no look-up of the run's names (a scan of all its points, 9 ms at 100k,
        # after every write); a short name ("success_rate") or an unknown one does.
        resolved = name if self._has_series(run_id, name) else self.resolve(run_id, name, run)
        raw = self._raw(run_id, resolved, run.updated_at)
        points = downsample(raw.column(x), raw.ids, raw.values, max_points)
        body = orjson.dumps({"run_id": run_id, "name": resolved, "x": x, "total_points": len(raw.ids), "points": points,
                             "downsampled": len(raw.ids) > max_points})
        return self._cache.put(key, body)

    def _raw(self, run_id: int, name: str, updated_at) -> RawSeries:
        """Every point of one series, kept in memory per (run, series). A newer state of the run reads only the
        points after the last one kept (the unique index on (job, name, env_steps) makes that a range read),
        once the last point kept is found unchanged; a resume that discarded it (its points after a checkpoint
        are made again, and SQLite may even reuse their row ids) makes a full read."""
        key = (run_id, name)
        kept: RawSeries | None = self._raws.get(key)
        if kept is not None and kept.updated_at == updated_at:
            return kept
        base = and_(MetricPoint.job_id == run_id, MetricPoint.name == name)
        columns = (MetricPoint.id, MetricPoint.env_steps, MetricPoint.epoch, MetricPoint.wall_time_s, MetricPoint.value)
        with self.db.read() as s:
            last = None
            if kept is not None and len(kept.ids):
                last = s.execute(select(*columns).where(base, MetricPoint.env_steps == int(kept.env_steps[-1]))).first()
            if last is not None and tuple(last) == kept.last:
                rows = s.execute(select(*columns).where(base, MetricPoint.env_steps > int(kept.env_steps[-1]))
                                 .order_by(MetricPoint.env_steps)).all()
                raw = kept.extended(rows, updated_at)
            else:
                raw = RawSeries.of(s.execute(select(*columns).where(base).order_by(MetricPoint.env_steps)).all(), updated_at)
        return self._raws.put(key, raw)

    def _has_series(self, run_id: int, name: str) -> bool:
        with self.db.read() as s:
            return s.scalar(select(MetricPoint.id).where(MetricPoint.job_id == run_id, MetricPoint.name == name).limit(1)) is not None

    def curve(self, run: Job, name: str, x: XAxis) -> tuple[np.ndarray, np.ndarray]:
        """Every point of one series as (x, values), ordered by (x, row id): the sweeps' curves, from the same
        raw series in memory as the downsampled ones."""
        raw = self._raw(run.id, name, run.updated_at)
        order = np.lexsort((raw.ids, raw.column(x)))
        return raw.column(x)[order].astype(float), raw.values[order]

    def csv(self, run_id: int, name: str | None) -> Iterator[str]:
        """The full series (all of a run's series without ``name``) as CSV chunks, each row with the code
        version that produced the run (its provenance; ``unknown`` before it was recorded). Checks and the
        query run now, before the response starts: an error must still become its status code."""
        run = self.runs.get(run_id)
        code = (run.provenance or {}).get("code") or "unknown"
        where = [MetricPoint.job_id == run_id]
        if name:
            where.append(MetricPoint.name == self.resolve(run_id, name))
        with self.db.read() as s:
            rows = s.execute(
                select(MetricPoint.name, MetricPoint.env_steps, MetricPoint.epoch, MetricPoint.wall_time_s, MetricPoint.value)
                .where(*where).order_by(MetricPoint.name, MetricPoint.env_steps)
            ).all()
        return csv_chunks(["name", "env_steps", "epoch", "wall_time_s", "value", "code"], [(*row, code) for row in rows])


class RawSeries:
    """One series' points as arrays ordered by env steps (their row ids, both x axes, wall times, values)."""

    def __init__(self, ids, env_steps, epochs, wall, values, updated_at) -> None:
        self.ids, self.env_steps, self.epochs, self.wall, self.values = ids, env_steps, epochs, wall, values
        self.updated_at = updated_at

    @classmethod
    def of(cls, rows, updated_at) -> RawSeries:
        cols = list(zip(*rows)) if rows else [(), (), (), (), ()]
        return cls(np.array(cols[0], np.int64), np.array(cols[1], np.int64), np.array(cols[2], np.int64),
                   np.array(cols[3], float), np.array(cols[4], float), updated_at)

    def extended(self, rows, updated_at) -> RawSeries:
        if not rows:
            return RawSeries(self.ids, self.env_steps, self.epochs, self.wall, self.values, updated_at)
        new = RawSeries.of(rows, updated_at)
        return RawSeries(*(np.concatenate([a, b]) for a, b in zip(
            (self.ids, self.env_steps, self.epochs, self.wall, self.values), (new.ids, new.env_steps, new.epochs, new.wall, new.values))),
            updated_at)

    @property
    def last(self) -> tuple:
        """The last point as a row (id, env_steps, epoch, wall_time_s, value), to compare with the database's."""
        return (int(self.ids[-1]), int(self.env_steps[-1]), int(self.epochs[-1]), float(self.wall[-1]), float(self.values[-1]))

    def column(self, x: XAxis) -> np.ndarray:
        return self.env_steps if x == "env_steps" else self.epochs
