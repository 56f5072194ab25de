"""Workers through the real queue: `dualarm worker` processes, spawned job processes, real SB3 training on
the real env (smoke preset), a real SQLite file. Kills are real signals."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sqlalchemy import select, update

from envs.recording import EpisodeRecording
from storage import queue
from storage.artifacts import LocalArtifactStore
from storage.db import Database
from storage.models import Artifact, EvaluationEpisode, Job, MetricPoint, RecordedEpisode, Worker
from storage.enqueue import enqueue_evaluation, enqueue_training
from tests.conftest import alive, children_of

SMOKE = {"action_space": "cartesian_impedance", "clearance_mm": 2.0, "seed": 0, "preset": "smoke"}
pytestmark = pytest.mark.slow


@pytest.fixture
def service(tmp_path, database_url):
    """A data dir and a database (SQLite or PostgreSQL); ``start_worker`` runs `dualarm worker` processes on them."""
    env = {
        **os.environ,
        "DUALARM_DATA_DIR": str(tmp_path / "data"),
        "DUALARM_DATABASE_URL": database_url,
        "DUALARM_HEARTBEAT_S": "0.5",
        "DUALARM_LEASE_S": "4",
        "DUALARM_POLL_S": "0.2",
        "DUALARM_RETRY_BACKOFF_S": "0",
    }
    db = Database(database_url)
    procs, logs = [], []

    class Service:
        database = db
        store = LocalArtifactStore(tmp_path / "data" / "artifacts")
        logs = tmp_path

        def start_worker(self, *args, name="worker"):
            log = open(tmp_path / f"{name}.log", "w")
            logs.append(log)
            p = subprocess.Popen([sys.executable, "-m", "dualarm.cli", "worker", *args], env=env, stdout=log, stderr=subprocess.STDOUT)
            procs.append(p)
            return p

        def log(self, name="worker"):
            return (tmp_path / f"{name}.log").read_text()

    yield Service()
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait()
    for log in logs:
        log.close()
    db.dispose()


def wait_for(predicate, timeout, what):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def job(db, job_id) -> Job:
    return queue.get_job(db, job_id)


def metric_steps(db, job_id, name="train/episode_success"):
    with db.read() as s:
        return list(s.scalars(select(MetricPoint.env_steps).where(MetricPoint.job_id == job_id, MetricPoint.name == name).order_by(MetricPoint.id)))




def test_training_and_evaluation_jobs_end_to_end(service):
    db = service.database
    run = enqueue_training(db, SMOKE)
    evaluation = enqueue_evaluation(db, {"run_id": run.id, "kind": "disturbance", "settings": [0, 30], "episodes": 2, "record": 1})
    w = service.start_worker("--exit-when-idle")
    assert w.wait(timeout=240) == 0, service.log()

    r = job(db, run.id)
    assert r.status == "succeeded" and r.attempts == 1 and r.timesteps_done == 300 and r.progress == 1.0, r.error
    assert r.result["env_steps"] == 300 and r.result["epochs"] == 10 and r.latest_success_rate is not None
    assert metric_steps(db, run.id) == [30 * k for k in range(1, 11)]
    assert len(metric_steps(db, run.id, "eval/success_rate")) == 5
    with db.read() as s:
        kinds = {a.kind: a for a in s.scalars(select(Artifact).where(Artifact.job_id == run.id))}
    assert {"model", "checkpoint_model", "replay_buffer"} <= set(kinds) and "best_model" not in kinds  # it never inserted
    model_path = service.store.root / kinds["model"].key
    assert model_path.stat().st_size == kinds["model"].size_bytes
    # Plain SB3 outside this project loads the model.
    check = subprocess.run([sys.executable, "-c", f"from stable_baselines3 import SAC; m = SAC.load({str(model_path)!r}); print(m.observation_space)"],
                           capture_output=True, text=True, timeout=120)
    assert check.returncode == 0 and "desired_goal" in check.stdout, check.stderr

    e = job(db, evaluation.id)
    assert e.status == "succeeded", e.error
    summary = {row["setting"]: row for row in e.result["settings"]}
    assert set(summary) == {0.0, 30.0} and all(row["episodes"] == 2 for row in summary.values())
    assert summary[0.0]["mean_ee_offset_mm"] == pytest.approx(0.0, abs=1e-6)  # no force: the reference itself
    assert summary[30.0]["mean_ee_offset_mm"] > 1.0  # a 30 N push moves the end-effector
    with db.read() as s:
        episodes = s.scalars(select(EvaluationEpisode).where(EvaluationEpisode.job_id == evaluation.id)).all()
        recorded = s.scalars(select(RecordedEpisode).where(RecordedEpisode.job_id == evaluation.id)).all()
    assert len(episodes) == 4 and {ep.seed for ep in episodes} == {0, 1}
    # Penetration and the physical rule are stored with every episode (migration 0004).
    for ep in episodes:
        assert ep.max_penetration_mm is not None and ep.max_penetration_mm >= ep.max_penetration_inserted_mm >= 0.0
        assert ep.physical_success == (ep.success and ep.max_penetration_inserted_mm < 0.5 * SMOKE["clearance_mm"])
    assert all(row["max_penetration_mm"] == max(ep.max_penetration_mm for ep in episodes if ep.setting == setting)
               for setting, row in summary.items())
    assert len(recorded) == 2 and {r.setting for r in recorded} == {0.0, 30.0}  # the first episode of each setting
    linked = {ep.recorded_episode_id for ep in episodes if ep.recorded_episode_id}
    assert linked == {r.id for r in recorded}
    rec = EpisodeRecording.from_bytes(service.store.get_bytes(recorded[1].artifact_key))
    assert rec.n_steps == 30 and rec.disturbance_active.any() == (recorded[1].setting > 0)
    with db.read() as s:
        (wk,) = s.scalars(select(Worker)).all()
    assert wk.status == "stopped" and wk.device == "cpu"


def test_sigkill_of_a_worker_mid_training_resumes_from_the_checkpoint_on_another(service):
    db = service.database
    run = enqueue_training(db, {**SMOKE, "total_timesteps": 1500})
    w1 = service.start_worker(name="w1")
    counters = service.store.root / f"runs/{run.id}/checkpoints/latest/counters.json"
    def checkpointed_steps() -> int:
        try:
            return json.loads(counters.read_text())["env_steps"]
        except (OSError, ValueError, KeyError):  # not there yet, or its directory being swapped in
            return 0

    # The kill comes after a checkpoint at >= 240 env steps (the progress counter alone runs ahead of the
    # checkpoint being written: a faster env made the test kill it between the two).
    wait_for(lambda: checkpointed_steps() >= 240, 180, "a checkpoint at 240 env steps or more")
    kids = children_of(w1.pid)
    assert kids, "the job runs in a child process"
    w1.send_signal(signal.SIGKILL)
    w1.wait()
    wait_for(lambda: not any(alive(k) for k in kids), 10, "the orphaned job process to die with its worker")
    killed_at = job(db, run.id)
    assert killed_at.status == "running" and killed_at.attempts == 1  # until its lease runs out

    w2 = service.start_worker("--max-jobs", "1", name="w2")  # it claims the job once its lease (4 s) has run out
    assert w2.wait(timeout=240) == 0, service.log("w2")
    r = job(db, run.id)
    assert r.status == "succeeded" and r.attempts == 2, r.error
    assert r.result["resumed_from_env_steps"] >= 240  # the step counter did not restart
    assert r.result["env_steps"] == 1500 and r.result["epochs"] == 50
    steps = metric_steps(db, run.id)
    assert steps == [30 * k for k in range(1, 51)]  # every episode once, in order, none twice
    assert "lease expired" not in (r.error or "")


def test_cancel_a_running_job_keeps_what_it_wrote(service):
    db = service.database
    run = enqueue_training(db, {**SMOKE, "total_timesteps": 50_000})
    w = service.start_worker("--max-jobs", "1")
    wait_for(lambda: job(db, run.id).timesteps_done >= 120, 180, "120 env steps")
    assert queue.cancel(db, run.id) == "running"
    assert w.wait(timeout=60) == 0, service.log()
    r = job(db, run.id)
    assert r.status == "cancelled" and r.finished_at is not None
    steps = metric_steps(db, run.id)
    assert len(steps) >= 4 and r.result["env_steps"] >= steps[-1]
    assert (service.store.root / f"runs/{run.id}/checkpoints/latest/model.zip").exists()  # stopped with a checkpoint


def test_warm_stop_on_sigterm_gives_the_job_back_and_the_next_worker_finishes_it(service):
    db = service.database
    run = enqueue_training(db, {**SMOKE, "total_timesteps": 1200})
    w1 = service.start_worker(name="w1")
    wait_for(lambda: job(db, run.id).timesteps_done >= 120, 180, "120 env steps")
    w1.send_signal(signal.SIGTERM)
    assert w1.wait(timeout=60) == 0, service.log("w1")
    back = job(db, run.id)
    assert back.status == "queued" and back.attempts == 0  # a warm stop is not a failed attempt
    assert "given back to the queue" in service.log("w1")
    w2 = service.start_worker("--exit-when-idle", name="w2")
    assert w2.wait(timeout=240) == 0, service.log("w2")
    r = job(db, run.id)
    assert r.status == "succeeded" and r.attempts == 1 and r.result["resumed_from_env_steps"] >= 120
    steps = metric_steps(db, run.id)
    # The stop came mid-episode: that partial episode is dropped and the resumed run starts a new one, so
    # later episodes end at other steps; every point still comes once, in order, up to the budget.
    assert steps == sorted(set(steps)) and 1200 - 30 < steps[-1] <= 1200 and r.result["env_steps"] == 1200
    stopped_at = r.result["resumed_from_env_steps"]
    assert [x for x in steps if x <= stopped_at] == [30 * k for k in range(1, stopped_at // 30 + 1)]
    assert [x for x in steps if x > stopped_at] == list(range(stopped_at + 30, 1201, 30))


def test_crashes_are_retried_then_failed_and_the_worker_goes_on(service):
    db = service.database
    crash = enqueue_training(db, {**SMOKE, "total_timesteps": 50_000}, max_attempts=2, priority=1)
    after = enqueue_training(db, {**SMOKE, "seed": 1})
    w = service.start_worker("--exit-when-idle")
    for attempt in (1, 2):  # kill the job process (as the OOM killer would), twice
        wait_for(lambda: job(db, crash.id).attempts == attempt and children_of(w.pid), 120, f"attempt {attempt} running")
        time.sleep(1.0)
        for kid in children_of(w.pid):
            os.kill(kid, signal.SIGKILL)
    assert w.wait(timeout=240) == 0, service.log()
    c = job(db, crash.id)
    assert c.status == "failed" and c.attempts == 2
    assert c.error.startswith("job process died without reporting (exit code -9")
    assert job(db, after.id).status == "succeeded"  # the worker survived and ran the next job


def test_a_corrupt_checkpoint_fails_the_job_clearly_without_retries(service):
    db = service.database
    run = enqueue_training(db, {**SMOKE, "total_timesteps": 50_000})
    w = service.start_worker("--max-jobs", "1")
    wait_for(lambda: job(db, run.id).timesteps_done >= 120, 180, "120 env steps")
    queue.cancel(db, run.id)
    assert w.wait(timeout=60) == 0
    checkpoint = service.store.root / f"runs/{run.id}/checkpoints/latest/model.zip"
    checkpoint.write_bytes(b"not a zip")
    with db.transaction() as s:  # as if its lease had been lost: queued again, to resume
        s.execute(update(Job).where(Job.id == run.id).values(status="queued", cancel_requested=False, finished_at=None))
    w = service.start_worker("--exit-when-idle", name="w2")
    assert w.wait(timeout=120) == 0, service.log("w2")
    r = job(db, run.id)
    assert r.status == "failed" and r.attempts == 2  # the first attempt (cancelled) and this one: no retry
    first_line = r.error.splitlines()[0]
    assert first_line.startswith("worker.training.train.CheckpointError: checkpoint ") and "cannot be loaded" in first_line
    assert "to restart the run from scratch" in first_line


def _in_process_worker(tmp_path, **options):
    """A Worker run in a thread of this process on a SQLite file (its job still runs in a spawned child)."""
    import threading

    from worker.loop import Worker, WorkerOptions

    url = f"sqlite:///{tmp_path / 'w.db'}"
    db = Database(url)
    worker = Worker(WorkerOptions(database_url=url, artifacts_dir=tmp_path / "artifacts", heartbeat_s=0.5, lease_s=30,
                                  poll_s=0.2, retry_backoff_s=0, max_jobs=1, **options))
    outcome = {}
    thread = threading.Thread(target=lambda: outcome.setdefault("rc", worker.run()), daemon=True)
    return db, worker, thread, outcome


def test_a_worker_that_loses_its_lease_kills_its_job_and_never_writes_again(tmp_path):
    """Another worker took the job (its lease was taken over): the job process is killed at the next heartbeat,
    before it can write beside the new owner, and the row stays the new owner's."""
    db, worker, thread, _ = _in_process_worker(tmp_path)
    run = enqueue_training(db, {**SMOKE, "total_timesteps": 50_000})
    thread.start()
    wait_for(lambda: job(db, run.id).timesteps_done >= 60, 180, "60 env steps")
    kids = [k for k in children_of(os.getpid()) if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes()]
    assert len(kids) == 1, kids  # the job process (not multiprocessing's resource tracker)
    with db.transaction() as s:  # as a claim by another worker after this one's lease had lapsed
        s.execute(update(Job).where(Job.id == run.id).values(worker_id="the-new-owner"))
    thread.join(timeout=15)
    assert not thread.is_alive(), "the worker did not give the job up"
    wait_for(lambda: not alive(kids[0]), 10, "the job process to be killed")
    stolen = job(db, run.id)
    assert stolen.worker_id == "the-new-owner" and stolen.status == "running"
    points = len(metric_steps(db, run.id))
    time.sleep(1.5)
    assert len(metric_steps(db, run.id)) == points  # nothing written after the lease was lost
    db.dispose()


def test_a_cold_stop_kills_the_job_at_once_and_gives_it_back(tmp_path):
    db, worker, thread, outcome = _in_process_worker(tmp_path)
    run = enqueue_training(db, {**SMOKE, "total_timesteps": 50_000})
    thread.start()
    wait_for(lambda: job(db, run.id).timesteps_done >= 60, 180, "60 env steps")
    kids = [k for k in children_of(os.getpid()) if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes()]
    stopped_at = time.monotonic()
    worker.cold_stop("test")
    thread.join(timeout=10)
    assert not thread.is_alive() and outcome["rc"] == 0
    assert time.monotonic() - stopped_at < 5  # within the stop poll, not a heartbeat or a checkpoint later
    assert kids and not any(alive(k) for k in kids)
    back = job(db, run.id)
    assert back.status == "queued" and back.attempts == 0 and back.worker_id is None  # resumable, no attempt spent
    db.dispose()


def test_a_smoke_run_with_every_demonstration_option_runs_through_a_worker_and_its_model_is_evaluated(service):
    db = service.database
    options = {"demonstrations": 2, "demo_batch_share": 0.5, "bc_weight": 1.0, "bc_pretrain_steps": 5, "demo_starts": 0.5,
               "critic_layer_norm": True, "normalize_observations": True, "dagger_rounds": 1, "dagger_episodes": 2}
    run = enqueue_training(db, {**SMOKE, **options})
    evaluation = enqueue_evaluation(db, {"run_id": run.id, "kind": "standard", "episodes": 2, "model": "best"})
    w = service.start_worker("--exit-when-idle")
    assert w.wait(timeout=300) == 0, service.log()
    r = job(db, run.id)
    assert r.status == "succeeded" and r.timesteps_done == 300, r.error
    expected = {"train/bc_loss", "train/q_filter_accept", "train/demo_start_k", "train/demonstration_successes",
                "train/dagger_labelled_states"}
    assert {n for n in expected if metric_steps(db, run.id, n)} == expected
    e = job(db, evaluation.id)
    assert e.status == "succeeded" and e.result["settings"][0]["episodes"] == 2, e.error
    # a smoke run never inserts, so it has no best model: the evaluation of its "best" used the final model and says so
    assert e.result["model"] == {"asked": "best", "used": "final", "epoch": 10, "env_steps": 300, "untrained": True}


def test_a_fine_tune_through_a_worker_starts_from_its_source_runs_model(service):
    """``init_from_run``: the worker finds the source's model in the store and the run starts from it (a budget
    within ``learning_starts``: no gradient step, so its saved policy is the source's, input statistics and
    entropy coefficient included); a source without the model asked for fails the run at once, saying so."""
    import torch
    from stable_baselines3 import SAC

    from jobs.artifacts import run_artifact_key

    db = service.database
    options = {**SMOKE, "critic_layer_norm": True, "normalize_observations": True}
    source = enqueue_training(db, options, priority=3)
    tune = enqueue_training(db, {**options, "seed": 1, "total_timesteps": 60, "init_from_run": source.id,
                                 "init_from_model": "final", "anchor_weight": 1.0}, priority=2)
    no_best = enqueue_training(db, {**options, "seed": 2, "init_from_run": source.id}, priority=1)
    w = service.start_worker("--exit-when-idle")
    assert w.wait(timeout=600) == 0, service.log()  # three smoke runs
    assert job(db, source.id).status == "succeeded"
    t = job(db, tune.id)
    assert t.status == "succeeded" and t.result["env_steps"] == 60 and t.result["gradient_steps"] == 0, t.error
    with db.read() as s:
        (steps,) = s.scalars(select(MetricPoint.value).where(MetricPoint.job_id == tune.id,
                                                             MetricPoint.name == "train/init_model_env_steps")).all()
    assert steps == 300
    theirs, ours = (SAC.load(service.store.local_path(run_artifact_key(j.id, "final")), device="cpu") for j in (source, tune))
    assert set(theirs.policy.state_dict()) == set(ours.policy.state_dict())
    counts = [v for k, v in theirs.policy.state_dict().items() if k.endswith("obs_count")]
    assert counts and all(c > 0 for c in counts)  # the source's input statistics, updated by its training, are in it
    for key, value in theirs.policy.state_dict().items():
        assert torch.equal(value, ours.policy.state_dict()[key]), key
    assert torch.equal(theirs.log_ent_coef, ours.log_ent_coef)
    n = job(db, no_best.id)
    assert n.status == "failed" and n.attempts == 1
    assert f"init_from_run={source.id}: run {source.id} has no best model" in n.error


def test_a_warm_stop_logs_what_it_kept_of_the_job():
    from worker.loop import _stopped_what

    assert _stopped_what("train", {"env_steps": 1200, "model_key": None}) == "checkpointed and given back to the queue"
    # stopped during its demonstrations or DAgger rounds: no checkpoint, the run starts again
    assert "before its first checkpoint" in _stopped_what("train", {"env_steps": 0, "model_key": None})
    assert "episodes kept" in _stopped_what("evaluate", {"settings": []})
