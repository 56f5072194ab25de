"""A study's evaluations are queued in the transaction that marks its run succeeded: the ones that apply to the
run, once, none for a cancelled study or a run of no study (SQLite and PostgreSQL)."""

import pytest
from sqlalchemy import select, update

from storage.enqueue import enqueue_training
from jobs.study import plan
from storage import queue
from storage.db import Database, upgrade
from storage.models import Job, Study, utcnow
from storage.studies import create_study


@pytest.fixture
def db(database_url):
    upgrade(database_url)
    database = Database(database_url)
    yield database
    database.dispose()


def _study(db, overrides=None):
    p = plan("smoke", overrides, max_runs=100)
    with db.transaction() as s:
        study = create_study(s, name="t", definition="smoke", spec=p.spec.model_dump(mode="json"),
                             evaluations=[{"panel": e.panel, "config": e.config, "only": e.only, "episodes": e.episodes} for e in p.evaluations])
        study_id = study.id
    runs = [enqueue_training(db, c, study_id=study_id, priority=3) for c in p.runs]
    return study_id, runs


def _finish(db, job_id):
    job = queue.claim(db, "w", lease_s=60)
    assert job.id == job_id
    return queue.complete(db, job_id, "w", {"ok": True})


def _evaluations(db, run_id):
    with db.read() as s:
        return list(s.scalars(select(Job).where(Job.kind == "evaluate", Job.run_id == run_id).order_by(Job.id)))


def test_a_succeeded_run_gets_the_evaluations_that_apply_to_it(db):
    study_id, runs = _study(db, {"grid": {"action_space": ["joint_position"]}})
    two_mm, half_mm = runs  # clearance 2.0, then 0.5
    assert _finish(db, two_mm.id)
    evals = _evaluations(db, two_mm.id)
    assert [e.config["kind"] for e in evals] == ["disturbance_recovery", "peg_offset", "transfer"]
    assert {e.study_id for e in evals} == {study_id} and {e.priority for e in evals} == {4}  # before the study's next run
    assert [e.total_timesteps for e in evals] == [2, 3, 2]
    assert all(e.config["run_id"] == two_mm.id and e.status == "queued" for e in evals)
    # transfer applies at 2 mm only
    job = queue.claim(db, "w", lease_s=60, kinds=["train"])
    assert job.id == half_mm.id and queue.complete(db, half_mm.id, "w")
    assert [e.config["kind"] for e in _evaluations(db, half_mm.id)] == ["disturbance_recovery", "peg_offset"]
    # a second completion changes nothing and queues nothing
    assert not queue.complete(db, half_mm.id, "w")
    assert len(_evaluations(db, half_mm.id)) == 2


def test_cancelled_study_and_plain_runs_queue_nothing(db):
    study_id, runs = _study(db, {"grid": {"action_space": ["joint_position"], "clearance_mm": [2.0]}})
    with db.transaction() as s:
        s.execute(update(Study).where(Study.id == study_id).values(cancelled_at=utcnow()))
    assert _finish(db, runs[0].id)
    assert _evaluations(db, runs[0].id) == []
    plain = enqueue_training(db, {"action_space": "joint_position", "clearance_mm": 2.0, "seed": 0, "preset": "smoke"})
    assert _finish(db, plain.id)
    assert _evaluations(db, plain.id) == []


def test_a_failed_run_gets_no_evaluations(db):
    _, runs = _study(db, {"grid": {"action_space": ["joint_position"], "clearance_mm": [2.0]}})
    queue.claim(db, "w", lease_s=60)
    assert queue.fail(db, runs[0].id, "w", "boom", retry=False) == "failed"
    assert _evaluations(db, runs[0].id) == []
