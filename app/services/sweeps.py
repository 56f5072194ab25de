"""Sweeps: a grid of training runs queued together, its status and its curves (mean +- std over seeds)."""

from __future__ import annotations

import collections
from typing import Any

import numpy as np

from app.schemas import SweepCreate, SweepOut
from app.services.curves import mean_std_on_grid
from app.services.errors import NotFound
from app.services.metrics import MetricService
from app.services.runs import RunService
from jobs.config import TrainConfig
from jobs.grid import GridError, expand_grid
from jobs.vocabulary import XAxis
from jobs.validation import InvalidInput
from storage.db import Database
from storage.idempotency import KeyClaim
from storage.idempotency import record as record_key
from storage.models import Job, Sweep


def grid_configs(base: dict[str, Any], grid: dict[str, list], max_runs: int) -> list[TrainConfig]:
    """``jobs.grid.expand_grid`` with a 422 naming the key (``body.grid.<key>``) for a grid that cannot be expanded."""
    try:
        return expand_grid(base, grid, max_runs, limit_name="DUALARM_MAX_SWEEP_RUNS")
    except GridError as exc:
        raise exc.under("body", "grid") from None


class SweepService:
    def __init__(self, db: Database, runs: RunService, metrics: MetricService, *, max_runs: int) -> None:
        self.db, self.runs, self.metrics, self.max_runs = db, runs, metrics, max_runs

    def create(self, base: dict[str, Any], grid: dict[str, list], *, name: str | None, priority: int,
               max_attempts: int, idempotency: KeyClaim | None = None) -> SweepOut:
        configs = grid_configs(base, grid, self.max_runs)
        for config in configs:
            try:
                self.runs.check(config)
            except InvalidInput as exc:
                raise exc.under("body") from None
        with self.db.transaction() as s:
            sweep = Sweep(name=name, base=base, grid=grid)
            s.add(sweep)
            s.flush()
            sweep_id = sweep.id
            if idempotency is not None:
                record_key(s, idempotency, sweep_id)  # the runs follow: a retry of a sweep cut short returns it as it is
        for config in configs:
            self.runs.create(config, priority=priority, max_attempts=max_attempts, sweep_id=sweep_id)
        return self.get(sweep_id)

    def submit(self, body: SweepCreate, *, idempotency: KeyClaim | None = None) -> SweepOut:
        """The create route's call (``app.deps.Creates``)."""
        return self.create(body.base, body.grid, name=body.name, priority=body.priority, max_attempts=body.max_attempts,
                           idempotency=idempotency)

    def out(self, sweep_id: int) -> SweepOut:
        return self.get(sweep_id)

    def row(self, sweep_id: int) -> Sweep:
        with self.db.read() as s:
            sweep = s.get(Sweep, sweep_id)
        if sweep is None:
            raise NotFound(f"no sweep with id {sweep_id}")
        return sweep

    def _runs(self, sweep_id: int) -> list[Job]:
        return self.runs.list(sweep_id=sweep_id, sort="id", limit=10_000)[0]

    def get(self, sweep_id: int) -> SweepOut:
        sweep = self.row(sweep_id)
        runs = self._runs(sweep_id)
        counts = collections.Counter(r.status for r in runs)
        return SweepOut(id=sweep.id, name=sweep.name, base=sweep.base, grid=sweep.grid, created_at=sweep.created_at,
                        run_ids=[r.id for r in runs], status_counts=dict(counts))

    def curves(self, sweep_id: int, name: str, *, x: XAxis, points: int) -> dict:
        """Curves grouped by every grid key except seed: per group the mean and std over its runs (seeds) on a
        common x-axis (``curves.mean_std_on_grid``)."""
        sweep = self.row(sweep_id)
        runs = self._runs(sweep_id)
        group_keys = [k for k in sweep.grid if k != "seed"]
        groups: dict[tuple, list[Job]] = {}
        for run in runs:
            groups.setdefault(tuple(run.config.get(k) for k in group_keys), []).append(run)
        series = {run.id: self._series(run, name, x) for run in runs}
        out = [{"group": dict(zip(group_keys, key)), "run_ids": [r.id for r in members],
                **mean_std_on_grid([series[r.id] for r in members], points)}
               for key, members in groups.items()]
        return {"sweep_id": sweep_id, "name": name, "x_axis": x, "group_keys": group_keys, "groups": out}

    def _series(self, run: Job, name: str, x: XAxis) -> tuple[np.ndarray, np.ndarray]:
        try:
            metric = self.metrics.resolve(run.id, name, run)
        except InvalidInput:  # a run that has points, but none of this series yet: an empty series
            return np.zeros(0), np.zeros(0)
        return self.metrics.curve(run, metric, x)
