"""The training function's metric sink for a queued job: points go to the database as they happen.

Batched: points are buffered and written in one transaction every ``flush_every_s`` seconds or
``flush_every_points`` points (whichever comes first), and always before a checkpoint (the training hooks
flush then), so a run with 100k points costs a few hundred transactions, curves lag by at most a few
seconds, and a crash loses only points after the last checkpoint, which the resumed run makes again.
The job's progress (``timesteps_done``) and latest evaluation success rate go out with the same transaction.

A database that goes away for a while (a PostgreSQL restart, a failover) costs the run nothing: a write is tried
again for up to ``outage_s`` seconds with its points kept (``storage.db.retry_transient``), and only then does the
error end the job (which is retried from its checkpoint).
"""

from __future__ import annotations

import time

from sqlalchemy.exc import IntegrityError

from jobs.vocabulary import SUCCESS_METRIC
from storage import results
from storage.db import OUTAGE_S, Database, retry_transient
from worker.training.sinks import MetricPoint


class DatabaseMetricSink:
    def __init__(self, db: Database, job_id: int, *, flush_every_s: float = 2.0, flush_every_points: int = 1000,
                 outage_s: float = OUTAGE_S) -> None:
        self.db = db
        self.outage_s = outage_s
        self.job_id = job_id
        self.flush_every_s = flush_every_s
        self.flush_every_points = flush_every_points
        self._pending: list[MetricPoint] = []
        self._progress: int | None = None
        self._last_flush = time.monotonic()
        self.transactions = 0  # for the ingestion benchmark

    def write(self, points: list[MetricPoint]) -> None:
        self._pending.extend(points)
        if len(self._pending) >= self.flush_every_points or time.monotonic() - self._last_flush >= self.flush_every_s:
            self.flush()

    def set_progress(self, env_steps: int, *_: object) -> None:
        """``on_progress(env_steps, total, epoch)`` of the training function: the env steps are stored with the
        next flush (the job row already holds its total; epochs are in the points)."""
        self._progress = env_steps

    def flush(self) -> None:
        points, self._pending = self._pending, []
        progress, self._progress = self._progress, None
        self._last_flush = time.monotonic()
        if not points and progress is None:
            return
        # a run's latest success, as its best and final: the physical share (at 0.5 mm the inserted share,
        # ``eval/success_rate``, overstates a policy that presses)
        success = [p.value for p in points if p.name == SUCCESS_METRIC]
        tries = 0

        def write() -> None:
            nonlocal tries
            tries += 1
            try:
                with self.db.transaction() as s:
                    results.append_points(s, self.job_id, points, timesteps_done=progress,
                                          latest_success_rate=success[-1] if success else None)
            except IntegrityError:
                # After a try that failed, a duplicate means that try committed and only its answer was lost
                # (a connection cut during COMMIT): a transaction is all or nothing, so every point is stored.
                if tries == 1:
                    raise

        retry_transient(write, within_s=self.outage_s, what=f"job {self.job_id}: metric write")
        self.transactions += 1

    def discard_after(self, env_steps: int) -> None:
        """A resumed job drops the points after its checkpoint: they come again."""
        self._pending = [p for p in self._pending if p.env_steps <= env_steps]

        def write() -> None:
            with self.db.transaction() as s:
                results.discard_points_after(s, self.job_id, env_steps)

        retry_transient(write, within_s=self.outage_s, what=f"job {self.job_id}: discarding points after a resume")
        self.transactions += 1
