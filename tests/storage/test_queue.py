"""The queue on a real SQLite database: migrations, claim order, concurrency, leases, retries, cancellation,
validation before enqueue, and the batched metric sink."""

import datetime as dt
import json
import multiprocessing as mp
import threading
import time

import pytest
from sqlalchemy import delete, func, insert, select, update
from sqlalchemy.exc import IntegrityError

from storage import queue
from storage.db import Database, downgrade, upgrade
from storage.models import Job, MetricPoint, utcnow
from worker.db_sink import DatabaseMetricSink
from jobs.validation import InvalidInput
from storage.enqueue import enqueue_evaluation, enqueue_training
from worker.training.sinks import MetricPoint as Point

SMOKE = {"action_space": "cartesian_impedance", "clearance_mm": 2.0, "seed": 0, "preset": "smoke"}


@pytest.fixture
def db(database_url):
    database = Database(database_url)
    yield database
    database.dispose()


def _jobs(db, n, **kw):
    return [queue.enqueue(db, "train", {"n": i}, **kw).id for i in range(n)]


def _tables(url) -> set[str]:
    from sqlalchemy import inspect

    d = Database(url, migrate=False)
    try:
        return set(inspect(d.engine).get_table_names())
    finally:
        d.dispose()


def test_migrations_upgrade_downgrade_upgrade(database_url):
    url = database_url
    upgrade(url)
    tables = _tables(url)
    assert {"jobs", "sweeps", "metric_points", "evaluation_episodes", "recorded_episodes", "artifacts", "workers"} <= tables
    d = Database(url, migrate=False)
    if d.backend == "sqlite":
        with d.engine.connect() as c:
            assert c.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert c.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
    d.dispose()
    downgrade(url)
    assert _tables(url) == {"alembic_version"}
    upgrade(url)
    d = Database(url, migrate=False)
    assert queue.enqueue(d, "train", {}).status == "queued"
    d.dispose()


def test_claim_takes_highest_priority_then_oldest(db):
    low = _jobs(db, 2)
    high = queue.enqueue(db, "train", {}, priority=5).id
    assert queue.claim(db, "w", 60).id == high
    assert queue.claim(db, "w", 60).id == low[0]
    job = queue.claim(db, "w", 60)
    assert job.id == low[1] and job.status == "running" and job.attempts == 1 and job.worker_id == "w"
    assert job.lease_expires_at > utcnow() and job.started_at is not None
    assert queue.claim(db, "w", 60) is None


def test_claim_filters_by_kind(db):
    train = queue.enqueue(db, "train", {}).id
    evaluation = queue.enqueue(db, "evaluate", {}).id
    assert queue.claim(db, "w", 60, kinds=["evaluate"]).id == evaluation
    assert queue.claim(db, "w", 60, kinds=["evaluate"]) is None
    assert queue.claim(db, "w", 60, kinds=["train"]).id == train


def _drain(url, name, out_path, barrier):
    """A consumer process: claim and complete until the queue is empty; record every claim and every error."""
    d = Database(url, migrate=False)
    claimed, errors = [], []
    barrier.wait()
    while True:
        try:
            job = queue.claim(d, name, 30)
            if job is None:
                break
            claimed.append(job.id)
            if not queue.complete(d, job.id, name, {"by": name}):
                errors.append(f"complete refused for {job.id}")
        except Exception as exc:  # "database is locked" would land here
            errors.append(f"{type(exc).__name__}: {exc}")
    out_path.write_text(json.dumps({"claimed": claimed, "errors": errors}))
    d.dispose()


def _drain_with(db, tmp_path, n_jobs: int, n_procs: int) -> tuple[list[int], list[dict]]:
    """``n_procs`` spawned consumers drain ``n_jobs`` jobs; asserts every job claimed exactly once, no errors."""
    ids = _jobs(db, n_jobs)
    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(n_procs)
    outs = [tmp_path / f"w{i}.json" for i in range(n_procs)]
    procs = [ctx.Process(target=_drain, args=(db.url, f"w{i}", outs[i], barrier)) for i in range(n_procs)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(180)
        assert p.exitcode == 0
    reports = [json.loads(o.read_text()) for o in outs]
    assert [r["errors"] for r in reports] == [[]] * n_procs  # on SQLite: no "database is locked"
    assert sorted(i for r in reports for i in r["claimed"]) == ids  # every job, none twice
    assert sum(1 for r in reports if r["claimed"]) >= 2  # they really ran side by side
    with db.read() as s:
        rows = s.scalars(select(Job)).all()
    assert {(j.status, j.attempts) for j in rows} == {("succeeded", 1)}
    by_worker = {i: f"w{k}" for k, r in enumerate(reports) for i in r["claimed"]}
    assert all(j.result["by"] == by_worker[j.id] for j in rows)
    return ids, reports


def test_four_processes_claim_every_job_exactly_once(db, tmp_path):
    _drain_with(db, tmp_path, 120, 4)


def test_eight_processes_two_hundred_jobs(db, tmp_path):
    """The scale-out claim: 8 consumers, 200 jobs (SKIP LOCKED on PostgreSQL)."""
    _drain_with(db, tmp_path, 200, 8)


def test_expired_lease_is_reclaimed_and_the_old_owner_is_shut_out(db):
    (job_id,) = _jobs(db, 1)
    first = queue.claim(db, "w1", lease_s=0.2)
    assert queue.claim(db, "w2", lease_s=60) is None  # leased
    time.sleep(0.3)
    second = queue.claim(db, "w2", lease_s=60)
    assert second.id == first.id == job_id and second.attempts == 2 and second.worker_id == "w2"
    assert queue.heartbeat(db, job_id, "w1", 60) == queue.Lease(held=False, cancel_requested=False)
    assert not queue.complete(db, job_id, "w1", {})  # the old owner cannot finish it
    assert queue.heartbeat(db, job_id, "w2", 60).held
    assert queue.complete(db, job_id, "w2", {"ok": 1})
    assert queue.get_job(db, job_id).status == "succeeded"


def test_expired_lease_without_attempts_left_fails_with_the_reason(db):
    job_id = queue.enqueue(db, "train", {}, max_attempts=1).id
    queue.claim(db, "w1", lease_s=0.1)
    time.sleep(0.2)
    assert queue.claim(db, "w2", 60) is None
    job = queue.get_job(db, job_id)
    assert job.status == "failed" and "lease expired" in job.error and "w1" in job.error and job.finished_at


def test_retries_with_backoff_then_failed_with_the_error_kept(db):
    job_id = queue.enqueue(db, "train", {}, max_attempts=3).id
    job = queue.claim(db, "w", 60)
    assert queue.fail(db, job_id, "w", "RuntimeError: boom 1", backoff_s=60) == "queued"
    assert queue.claim(db, "w", 60) is None  # not before its backoff
    job = queue.get_job(db, job_id)
    assert job.error == "RuntimeError: boom 1"
    assert dt.timedelta(seconds=55) < job.available_at - utcnow() <= dt.timedelta(seconds=60)
    with db.transaction() as s:  # let the clock pass the backoff
        s.execute(update(Job).where(Job.id == job_id).values(available_at=utcnow()))
    assert queue.claim(db, "w", 60).attempts == 2
    assert queue.fail(db, job_id, "w", "RuntimeError: boom 2", backoff_s=0) == "queued"
    assert queue.claim(db, "w", 60).attempts == 3
    assert queue.fail(db, job_id, "w", "RuntimeError: boom 3", backoff_s=0) == "failed"
    job = queue.get_job(db, job_id)
    assert job.status == "failed" and job.error == "RuntimeError: boom 3" and job.finished_at is not None
    assert queue.claim(db, "w", 60) is None


def test_fail_without_retry_is_final(db):
    job_id = queue.enqueue(db, "train", {}, max_attempts=3).id
    queue.claim(db, "w", 60)
    assert queue.fail(db, job_id, "w", "CheckpointError: unreadable", retry=False) == "failed"


def test_cancel_queued_running_and_finished(db):
    a, b = _jobs(db, 2)
    assert queue.cancel(db, a) == "cancelled"
    assert queue.claim(db, "w", 60).id == b  # the cancelled one is never claimed
    assert queue.cancel(db, b) == "running"  # asked; the worker sees it at its heartbeat
    assert queue.heartbeat(db, b, "w", 60) == queue.Lease(held=True, cancel_requested=True)
    assert queue.mark_cancelled(db, b, "w", {"env_steps": 10})
    job = queue.get_job(db, b)
    assert job.status == "cancelled" and job.result == {"env_steps": 10}
    with pytest.raises(queue.JobFinished, match="already cancelled"):
        queue.cancel(db, b)
    with pytest.raises(queue.JobNotFound):
        queue.cancel(db, 999)


def test_requeue_gives_the_job_back_without_spending_an_attempt(db):
    (job_id,) = _jobs(db, 1)
    queue.claim(db, "w1", 60)
    assert queue.requeue(db, job_id, "w1")
    job = queue.get_job(db, job_id)
    assert job.status == "queued" and job.attempts == 0 and job.worker_id is None
    assert queue.claim(db, "w2", 60).attempts == 1


def test_invalid_training_config_is_rejected_before_it_is_queued(db):
    with pytest.raises(InvalidInput) as err:
        enqueue_training(db, {**SMOKE, "action_space": "telekinesis"})
    assert "action_space" in str(err.value) and "joint_position" in str(err.value) and "telekinesis" in str(err.value)
    assert err.value.errors[0]["loc"] == ["action_space"]
    with pytest.raises(InvalidInput, match="clearance_mm"):
        enqueue_training(db, {**SMOKE, "clearance_mm": -1})
    with pytest.raises(InvalidInput, match="overrides.learning_rat"):
        enqueue_training(db, {**SMOKE, "overrides": {"learning_rat": 1e-3}})
    with db.read() as s:
        assert s.scalar(select(func.count()).select_from(Job)) == 0
    job = enqueue_training(db, SMOKE)
    assert job.total_timesteps == 300 and job.config["preset"] == "smoke" and job.config["initial_offset"] == 0.10


def test_invalid_evaluation_config_is_rejected(db):
    run = enqueue_training(db, SMOKE)
    with pytest.raises(InvalidInput, match="settings"):
        enqueue_evaluation(db, {"run_id": run.id, "kind": "disturbance"})
    with pytest.raises(InvalidInput, match="settings must be empty"):
        enqueue_evaluation(db, {"run_id": run.id, "kind": "standard", "settings": [1]})
    with pytest.raises(InvalidInput, match="kind"):
        enqueue_evaluation(db, {"run_id": run.id, "kind": "earthquake"})
    with pytest.raises(InvalidInput, match="no training run 77"):
        enqueue_evaluation(db, {"run_id": 77, "kind": "standard"})
    job = enqueue_evaluation(db, {"run_id": run.id, "kind": "peg_offset", "settings": [0, 2, 4], "episodes": 5})
    assert job.run_id == run.id and job.total_timesteps == 15


def test_metric_sink_batches_and_never_stores_a_point_twice(db):
    job_id = enqueue_training(db, SMOKE).id
    sink = DatabaseMetricSink(db, job_id, flush_every_s=3600, flush_every_points=1000)
    for step in range(1, 10_001):
        sink.write([Point("train/episode_length", 30.0, step, step, step * 0.01)])
    sink.set_progress(10_000)
    sink.flush()
    assert sink.transactions == 11  # 10k points in 10 transactions, then one for the progress
    with db.read() as s:
        assert s.scalar(select(func.count()).select_from(MetricPoint).where(MetricPoint.job_id == job_id)) == 10_000
        assert s.get(Job, job_id).timesteps_done == 10_000
    sink.discard_after(4000)  # a resume from a checkpoint at 4000 env steps
    with db.read() as s:
        assert s.scalar(select(func.max(MetricPoint.env_steps)).where(MetricPoint.job_id == job_id)) == 4000
    # an evaluation whose inserted share (0.7) is above its physical share (0.4): a run's latest success is physical
    sink.write([Point("train/episode_length", 30.0, 4001, 4001, 1.0), Point("eval/success_rate", 0.7, 4001, 4001, 1.0),
                Point("eval/physical_success_rate", 0.4, 4001, 4001, 1.0)])
    sink.flush()
    assert queue.get_job(db, job_id).latest_success_rate == 0.4
    sink.write([Point("train/episode_length", 30.0, 4001, 4001, 1.0)])
    with pytest.raises(IntegrityError):
        sink.flush()  # the same point again is a bug, not silently dropped


class _FlakyDatabase:
    """The real database behind a connection that fails: ``down`` transactions raise before anything is
    written (the server is away), and with ``lose_answer`` the next one commits and then raises (the
    connection was cut while COMMIT's answer travelled back)."""

    def __init__(self, db, down: int = 0, lose_answer: bool = False):
        self.db, self.down, self.lose_answer = db, down, lose_answer

    def transaction(self):
        import contextlib

        from sqlalchemy.exc import OperationalError

        @contextlib.contextmanager
        def tx():
            if self.down > 0:
                self.down -= 1
                raise OperationalError("INSERT", {}, Exception("server closed the connection unexpectedly"))
            with self.db.transaction() as s:
                yield s
            if self.lose_answer:
                self.lose_answer = False
                raise OperationalError("COMMIT", {}, Exception("server closed the connection unexpectedly"))

        return tx()


@pytest.mark.parametrize("lose_answer", [False, True], ids=["away-then-back", "commit-answer-lost"])
def test_metric_sink_rides_out_a_database_outage_and_stores_each_point_once(db, lose_answer):
    job_id = enqueue_training(db, SMOKE).id
    flaky = _FlakyDatabase(db, down=3, lose_answer=lose_answer)
    sink = DatabaseMetricSink(flaky, job_id, flush_every_s=3600, outage_s=30)
    sink.write([Point("train/episode_length", 30.0, step, 0, 0.0) for step in range(1, 101)])
    sink.set_progress(100)
    sink.flush()  # three refused tries (and a commit whose answer is lost), then stored: no error, no duplicate
    assert flaky.down == 0 and not flaky.lose_answer
    with db.read() as s:
        assert s.scalar(select(func.count()).select_from(MetricPoint).where(MetricPoint.job_id == job_id)) == 100
        assert s.get(Job, job_id).timesteps_done == 100
    # an outage longer than outage_s ends in the database's error (the job fails and is retried from its checkpoint)
    sink = DatabaseMetricSink(_FlakyDatabase(db, down=100), job_id, flush_every_s=3600, outage_s=0.5)
    sink.write([Point("train/episode_length", 30.0, 101, 0, 0.0)])
    from sqlalchemy.exc import OperationalError
    with pytest.raises(OperationalError):
        sink.flush()


@pytest.mark.parametrize("attempts, max_attempts, retryable, backoff_s, expected", [
    (1, 3, True, 30.0, queue.RetryDecision(retry=True, delay_s=30.0)),  # the first retry waits the backoff
    (2, 3, True, 30.0, queue.RetryDecision(retry=True, delay_s=60.0)),  # doubled per attempt
    (3, 3, True, 30.0, queue.RetryDecision(retry=False)),  # attempts used up
    (1, 3, False, 30.0, queue.RetryDecision(retry=False)),  # an error retrying cannot fix
    (1, 1, True, 30.0, queue.RetryDecision(retry=False)),
    (9, 20, True, 30.0, queue.RetryDecision(retry=True, delay_s=queue.BACKOFF_CAP_S)),  # 30 * 2^8 s capped at an hour
    (1, 3, True, 0.0, queue.RetryDecision(retry=True, delay_s=0.0)),
])
def test_retry_decision(attempts, max_attempts, retryable, backoff_s, expected):
    assert queue.retry_decision(attempts, max_attempts, retryable=retryable, backoff_s=backoff_s) == expected


def test_a_cancel_asked_while_a_job_stops_or_fails_is_not_lost(db):
    a, b = _jobs(db, 2)
    queue.claim(db, "w", 60)
    queue.cancel(db, a)  # asked while it runs...
    assert queue.requeue(db, a, "w")  # ...and its worker stops warm at the same time
    job = queue.get_job(db, a)
    assert job.status == "cancelled" and job.finished_at is not None
    queue.claim(db, "w", 60)
    queue.cancel(db, b)
    assert queue.fail(db, b, "w", "RuntimeError: crashed while stopping", backoff_s=0) == "cancelled"
    assert queue.claim(db, "w", 60) is None


def test_cancel_of_a_job_whose_worker_died_does_not_wait_for_a_claim(db):
    (job_id,) = _jobs(db, 1)
    queue.claim(db, "dead-worker", lease_s=0.1)
    time.sleep(0.2)
    assert queue.cancel(db, job_id) == "cancelled"  # the lapsed lease is returned first, then cancelled at once


def _revision(db) -> int:
    with db.read() as s:
        return queue.jobs_revision(s)


def test_every_change_of_a_job_bumps_the_jobs_revision(db):
    """Migration 0003's triggers: the counter the API's runs-page cache trusts moves with every insert,
    update and delete of a job row, whoever makes it, and only then."""
    r = _revision(db)
    assert queue.current_jobs_revision(db) == r
    job = queue.enqueue(db, "train", {}).id
    assert _revision(db) == r + 1
    queue.claim(db, "w", 60)
    assert _revision(db) == r + 2
    queue.heartbeat(db, job, "w", 60)
    assert _revision(db) == r + 3
    with db.transaction() as s:
        s.execute(insert(MetricPoint).values(job_id=job, name="x", env_steps=1, epoch=1, wall_time_s=0.0, value=1.0))
    assert _revision(db) == r + 3  # another table
    with db.transaction() as s:
        s.execute(insert(Job), [{"kind": "train", "config": {}} for _ in range(3)])
    assert _revision(db) == r + 6  # one per row
    with db.transaction() as s:
        s.execute(update(Job).where(Job.id == -1).values(priority=1))
    assert _revision(db) == r + 6  # an update of no row
    with db.transaction() as s:
        s.execute(delete(Job).where(Job.id == job))
    assert _revision(db) == r + 7 == queue.current_jobs_revision(db)
    with pytest.raises(RuntimeError):  # a rolled-back change leaves it alone
        with db.transaction() as s:
            s.execute(update(Job).values(priority=2))
            raise RuntimeError("rolled back")
    assert _revision(db) == r + 7


@pytest.fixture
def postgres_url():
    from tests.conftest import _postgres_database

    yield from _postgres_database()


def test_the_revision_counter_adds_no_deadlock_on_postgresql(postgres_url):
    """Two transactions that update different jobs, one of them a second job the other holds: fine without a
    counter, and fine with it because its trigger is deferred to commit. (With an immediate trigger the first
    transaction would hold the counter while waiting for the second's row, which waits for the counter.)"""
    dbs = [Database(postgres_url), Database(postgres_url, migrate=False)]
    try:
        one, two = (queue.enqueue(dbs[0], "train", {}).id for _ in range(2))
        r = _revision(dbs[0])
        a_has_one, b_has_two = threading.Event(), threading.Event()
        errors = []

        def b() -> None:
            try:
                a_has_one.wait(10)
                with dbs[1].transaction() as s:
                    s.execute(update(Job).where(Job.id == two).values(priority=2))
                    b_has_two.set()
                    time.sleep(0.5)  # A now waits for this row
            except Exception as exc:  # noqa: BLE001 - reported below
                errors.append(exc)
                b_has_two.set()

        thread = threading.Thread(target=b)
        thread.start()
        with dbs[0].transaction() as s:
            s.execute(update(Job).where(Job.id == one).values(priority=1))
            a_has_one.set()
            assert b_has_two.wait(10)
            s.execute(update(Job).where(Job.id == two).values(priority=3))  # waits for B's commit
        thread.join(10)
        assert not errors, errors
        assert _revision(dbs[0]) == r + 3
        with dbs[0].read() as s:
            assert s.get(Job, two).priority == 3
    finally:
        for d in dbs:
            d.dispose()


def test_leases_are_measured_on_the_database_clock_so_a_skewed_worker_keeps_its_job(db, monkeypatch):
    """Worker w1's clock is 10 minutes slow. Its claim and heartbeats must still give it a lease that lasts
    lease_s on the database's clock, so that w2 (a correct clock) cannot take its live job. On PostgreSQL the
    statement itself reads the server's now(); a lease written from w1's clock would have expired 9 minutes
    ago and w2 would take the job. SQLite runs on one host, whose clock all its processes share: there the
    skew cannot happen, and the test shows that the host clock is what is used."""
    true_now = queue.utcnow
    if db.backend == "sqlite":
        clock = queue._now(db)
        assert isinstance(clock, dt.datetime) and abs(clock - true_now()) < dt.timedelta(seconds=5)
        return
    monkeypatch.setattr(queue, "utcnow", lambda: true_now() - dt.timedelta(minutes=10))  # w1's machine's clock
    (job_id,) = _jobs(db, 1)
    assert queue.claim(db, "w1", lease_s=60).id == job_id
    assert queue.heartbeat(db, job_id, "w1", lease_s=60).held
    monkeypatch.setattr(queue, "utcnow", true_now)  # w2's clock
    assert queue.claim(db, "w2", lease_s=60) is None  # w1's lease is live on the database's clock
    job = queue.get_job(db, job_id)
    assert job.status == "running" and job.worker_id == "w1"
    assert dt.timedelta(seconds=50) < job.lease_expires_at - true_now() <= dt.timedelta(seconds=61)
    assert queue.complete(db, job_id, "w1", {"ok": 1})
