"""A run's metric series: names, the downsampled series (cached per run state), CSV."""

from __future__ import annotations

from typing import Iterator

import orjson
from sqlalchemy import and_, func, select

from app.services.cache import LruCache
from app.services.curves import csv_chunks
from app.services.errors import BadRequest
from app.services.runs import RunService
from jobs.vocabulary import XAxis
from storage.db import Database
from storage.models import Job, MetricPoint

CACHE_SIZE = 512  # series bodies (about 30 kB each at 500 points) and name lists


class MetricService:
    """Every write of a run's points moves its ``updated_at`` in the same transaction (``storage.results``),
    so ``(run, updated_at)`` names the content of its series and a cache check costs one row read."""

    def __init__(self, db: Database, runs: RunService) -> None:
        self.db, self.runs = db, runs
        self._cache = LruCache(CACHE_SIZE)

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
        raise BadRequest(["query", "name"], f"name must be one of {names} (got {name!r})", name)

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
        """The series (JSON body) downsampled on the server: the x range cut into ``max_points`` buckets; per
        bucket the last point (x and value) and the min and max of its values, so peaks survive."""
        run = self.runs.get(run_id)
        key = ("series", run_id, name, max_points, x, run.updated_at)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        xcol = getattr(MetricPoint, x)
        # A full series name needs no look-up of the run's names (a scan of all its points, 9 ms at 100k,
        # after every write); a short name ("success_rate") or an unknown one does.
        resolved = name if self._has_series(run_id, name) else self.resolve(run_id, name, run)
        base = and_(MetricPoint.job_id == run_id, MetricPoint.name == resolved)
        with self.db.read() as s:  # the count, the range and the points from one snapshot
            n, lo, hi = s.execute(select(func.count(), func.min(xcol), func.max(xcol)).where(base)).one()
            if n <= max_points:
                rows = s.execute(select(xcol, MetricPoint.value).where(base).order_by(xcol, MetricPoint.id)).all()
                points = [{"x": int(r[0]), "value": r[1], "min": r[1], "max": r[1]} for r in rows]
            else:
                points = _bucketed(s, base, xcol, lo, hi, max_points)
        body = orjson.dumps({"run_id": run_id, "name": resolved, "x": x, "total_points": n, "points": points,
                             "downsampled": n > max_points})
        return self._cache.put(key, body)

    def _has_series(self, run_id: int, name: str) -> bool:
        with self.db.read() as s:
            return s.scalar(select(MetricPoint.id).where(MetricPoint.job_id == run_id, MetricPoint.name == name).limit(1)) is not None

    def points(self, run_id: int, name: str, x: XAxis) -> list[tuple[float, float]]:
        """Every point of one series, ordered by x (the sweeps' curves)."""
        xcol = getattr(MetricPoint, x)
        with self.db.read() as s:
            return [tuple(r) for r in s.execute(select(xcol, MetricPoint.value)
                                                .where(MetricPoint.job_id == run_id, MetricPoint.name == name).order_by(xcol))]

    def csv(self, run_id: int, name: str | None) -> Iterator[str]:
        """The full series (all of a run's series without ``name``) as CSV chunks. Checks and the query run
        now, before the response starts: an error must still become its status code."""
        self.runs.get(run_id)
        where = [MetricPoint.job_id == run_id]
        if name:
            where.append(MetricPoint.name == self.resolve(run_id, name))
        with self.db.read() as s:
            rows = s.execute(
                select(MetricPoint.name, MetricPoint.env_steps, MetricPoint.epoch, MetricPoint.wall_time_s, MetricPoint.value)
                .where(*where).order_by(MetricPoint.name, MetricPoint.env_steps)
            ).all()
        return csv_chunks(["name", "env_steps", "epoch", "wall_time_s", "value"], rows)


def _bucketed(s, base, xcol, lo, hi, max_points) -> list[dict]:
    """One point per bucket, ``bucket = floor((x - lo) * max_points / (hi - lo + 1))`` (integer arithmetic: the
    same on SQLite and PostgreSQL): the bucket's last x and its value, and the bucket's min and max."""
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
