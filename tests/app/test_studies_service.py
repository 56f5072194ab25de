"""The study service's bookkeeping on a real database, jobs moved by hand through the queue (no workers): a
study with a failed run still finishes, its progress counts finished jobs whole, and the report's verdicts
wait for what is missing."""

import pytest

from app.services import Services
from storage import queue
from storage.artifacts import LocalArtifactStore
from storage.db import Database, upgrade


@pytest.fixture
def services(database_url, tmp_path):
    upgrade(database_url)
    db = Database(database_url)
    yield Services(db, LocalArtifactStore(tmp_path / "artifacts"), max_sweep_runs=50, worker_alive_s=30)
    db.dispose()


def _claim(db, kind):
    job = queue.claim(db, "w", lease_s=60, kinds=[kind])
    assert job is not None
    return job


def test_a_study_with_a_failed_run_finishes(services):
    db = services.db
    study = services.studies.create("smoke", name="f", overrides={"grid": {"action_space": ["joint_position"]}}, priority=0)
    assert study["evaluations_planned"] == 5 and study["status"] == "queued" and study["progress"] == 0.0  # 3 at 2 mm, 2 at 0.5 mm
    first = _claim(db, "train")
    assert queue.fail(db, first.id, "w", "boom", retry=False) == "failed"
    second = _claim(db, "train")
    assert queue.complete(db, second.id, "w")
    study = services.studies.get(study["id"])
    assert study["runs"] == {"failed": 1, "succeeded": 1} and study["status"] == "queued"
    assert study["evaluations_planned"] == len(study["evaluation_ids"]) == (3 if second.clearance_mm == 2.0 else 2)
    assert study["progress"] == pytest.approx(2 / (2 + study["evaluations_planned"]))
    report = services.studies.report(study["id"])
    assert report["panels"]["learning"]["verdict"] == "pending"
    assert any(f"run {first.id}" in m and "failed" in m for m in report["panels"]["learning"]["missing"])
    while (job := queue.claim(db, "w", lease_s=60, kinds=["evaluate"])) is not None:
        assert queue.complete(db, job.id, "w")
    study = services.studies.get(study["id"])
    assert study["status"] == "finished" and study["progress"] == 1.0
    # cancelling a finished study changes no job
    assert services.studies.cancel(study["id"])["runs"] == {"failed": 1, "succeeded": 1}
