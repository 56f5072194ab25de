"""What the routes do, one service per resource, on top of the storage layer and the domain (``jobs``).

No HTTP here (``app.errors`` maps the exceptions of ``app.services.errors`` to statuses); no torch or SB3 (the
API process stays small). ``Services`` holds one of each, built once per process.
"""

from __future__ import annotations

from app.services.bundles import BundleService
from app.services.episodes import EpisodeService
from app.services.evaluations import EvaluationService
from app.services.metrics import MetricService
from app.services.runs import Jobs, RunService
from app.services.studies import StudyService
from app.services.sweeps import SweepService
from app.services.workers import WorkerService
from storage.artifacts import LocalArtifactStore
from storage.db import Database


class Services:
    def __init__(self, db: Database, store: LocalArtifactStore, *, max_sweep_runs: int, worker_alive_s: float) -> None:
        self.db, self.store = db, store
        jobs = Jobs(db)
        self.runs = RunService(db, store, jobs)
        self.metrics = MetricService(db, self.runs)
        self.evaluations = EvaluationService(db, jobs)
        self.episodes = EpisodeService(db, store, jobs)
        self.sweeps = SweepService(db, self.runs, self.metrics, max_runs=max_sweep_runs)
        self.studies = StudyService(db, store, self.runs, self.metrics, max_runs=max_sweep_runs)
        self.workers = WorkerService(db, alive_s=worker_alive_s)
        self.bundles = BundleService(db, store)

