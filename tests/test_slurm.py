"""Workers on a real Slurm: `dualarm workers slurm` against the single-node cluster of scripts/slurm_local.sh
(slurmctld + slurmd on this machine), a real PostgreSQL database, real `dualarm worker` job steps training the
smoke preset. Signals are Slurm's own: `scancel --signal=TERM` and a job's time limit.

Where no cluster answers, these tests skip and say why; DUALARM_REQUIRE_SLURM (set by .ci/run where this machine
can run one) turns that skip into a failure."""

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from sqlalchemy import select

from storage.db import Database
from storage.models import Job, MetricPoint, Worker
from tests.conftest import _postgres_database

ROOT = Path(__file__).resolve().parent.parent
SMOKE = {"action_space": "cartesian_impedance", "clearance_mm": 2.0, "preset": "smoke"}
pytestmark = pytest.mark.slow


def _cluster_state() -> str | None:
    if shutil.which("sinfo") is None:
        return None
    proc = subprocess.run(["sinfo", "-h", "-o", "%T"], capture_output=True, text=True, timeout=30)
    return proc.stdout.split()[0] if proc.returncode == 0 and proc.stdout.split() else None


@pytest.fixture(scope="module")
def slurm():
    state = _cluster_state()
    if state not in ("idle", "mixed", "allocated", "completing"):
        why = (f"no Slurm cluster answers here (sinfo: {state or 'none'}): run scripts/slurm_local.sh as root "
               "(a single-node cluster from Debian's slurm-wlm) to run the Slurm tests")
        if os.environ.get("DUALARM_REQUIRE_SLURM"):
            pytest.fail(f"DUALARM_REQUIRE_SLURM is set but {why}")
        pytest.skip(why)


@pytest.fixture
def cluster(slurm, tmp_path):
    """A PostgreSQL database, a shared artifact dir and a log dir; ``submit`` runs `dualarm workers slurm`."""
    gen = _postgres_database()
    url = next(gen)
    env = {**os.environ, "DUALARM_DATABASE_URL": url, "DUALARM_DATA_DIR": str(tmp_path / "data"),
           "DUALARM_ARTIFACTS_DIR": str(tmp_path / "shared"), "DUALARM_HEARTBEAT_S": "0.5", "DUALARM_LEASE_S": "6",
           "DUALARM_POLL_S": "0.2", "DUALARM_RETRY_BACKOFF_S": "0", "DUALARM_VISER_PORT": "0"}
    db = Database(url)
    submitted: list[str] = []

    class Cluster:
        database = db
        environ = env
        logs = tmp_path / "slurm-logs"

        def workers(self, *args: str, dry_run: bool = False) -> subprocess.CompletedProcess:
            # --local-database: this one-node cluster is this machine, and PostgreSQL listens on 127.0.0.1
            cmd = [sys.executable, "-m", "dualarm.cli", "workers", "slurm", "--local-database", "--log-dir", str(self.logs), *args]
            proc = subprocess.run(cmd + (["--dry-run"] if dry_run else []), env=env, capture_output=True, text=True, timeout=60)
            if not dry_run and proc.returncode == 0:
                submitted.append(proc.stdout.split("array ")[1].split(":")[0])
            return proc

        def submit(self, *args: str) -> list[str]:
            proc = self.workers(*args)
            assert proc.returncode == 0, proc.stderr
            return proc.stdout.split(": ", 1)[1].split(" (output")[0].split()

        def log(self, task: str) -> str:
            array, index = task.split("_")
            path = self.logs / f"dualarm-worker-{array}_{index}.out"
            return path.read_text() if path.exists() else ""

    yield Cluster()
    for array in submitted:
        subprocess.run(["scancel", "--signal=KILL", array], capture_output=True)
        subprocess.run(["scancel", array], capture_output=True)
    for array in submitted:  # the job steps must be gone before their database is dropped
        wait_for(lambda: not _in_queue(array), 120, f"Slurm array {array} to leave the queue")
    db.dispose()
    try:
        next(gen)
    except StopIteration:
        pass


def wait_for(predicate, timeout: float, what: str, every: float = 0.5):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def _in_queue(job: str) -> bool:
    proc = subprocess.run(["squeue", "-h", "-j", job, "-o", "%i"], capture_output=True, text=True)
    return bool(proc.stdout.strip())


def _job_state(task: str) -> str:
    proc = subprocess.run(["scontrol", "show", "job", task], capture_output=True, text=True)
    for word in proc.stdout.split():
        if word.startswith("JobState="):
            return word.split("=", 1)[1]
    return ""


def _enqueue(db: Database, **config) -> int:
    from storage.enqueue import enqueue_training

    return enqueue_training(db, {**SMOKE, **config}).id


def _job(db: Database, job_id: int) -> Job:
    with db.read() as s:
        return s.get(Job, job_id)


def _metric_steps(db: Database, job_id: int) -> list[int]:
    with db.read() as s:
        return list(s.scalars(select(MetricPoint.env_steps).where(MetricPoint.job_id == job_id, MetricPoint.name == "train/episode_success")
                              .order_by(MetricPoint.id)))


def _workers(db: Database) -> list[Worker]:
    with db.read() as s:
        return list(s.scalars(select(Worker)))


def _checkpointed_steps(cluster, run_id: int) -> int:
    counters = Path(cluster.environ["DUALARM_ARTIFACTS_DIR"]) / f"runs/{run_id}/checkpoints/latest/counters.json"
    try:
        return json.loads(counters.read_text())["env_steps"]
    except (OSError, ValueError, KeyError):
        return 0


def test_sqlite_is_refused_for_slurm_workers_the_dry_run_too(slurm, tmp_path):
    env = {**os.environ, "DUALARM_DATA_DIR": str(tmp_path)}
    env.pop("DUALARM_DATABASE_URL", None)
    for extra in (["--dry-run"], []):
        proc = subprocess.run([sys.executable, "-m", "dualarm.cli", "workers", "slurm", "--count", "2", *extra], env=env,
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and "DUALARM_DATABASE_URL" in proc.stderr and "SQLite" in proc.stderr, proc.stderr
        assert "#SBATCH" not in proc.stdout
    assert not (tmp_path / "slurm").exists()  # nothing was submitted


def test_the_dry_run_script_is_what_was_submitted(cluster):
    args = ["--count", "2", "--time", "00:05:00", "--cpus-per-task", "1", "--idle-exit-s", "2"]
    dry = cluster.workers(*args, dry_run=True)
    assert dry.returncode == 0 and dry.stdout.startswith("#!/bin/bash\n"), dry.stderr
    assert "#SBATCH --array=0-1" in dry.stdout and "#SBATCH --time=00:05:00" in dry.stdout
    assert "#SBATCH --signal=TERM@120" in dry.stdout and "--idle-exit-s 2" in dry.stdout
    tasks = cluster.submit(*args)
    assert len(tasks) == 2 and tasks[0].endswith("_0") and tasks[1].endswith("_1")
    stored = subprocess.run(["scontrol", "write", "batch_script", tasks[0], "-"], capture_output=True, text=True)
    assert stored.returncode == 0, stored.stderr
    assert stored.stdout == dry.stdout
    assert "postgresql" not in stored.stdout  # the database URL (a password, elsewhere) goes in the environment, not the kept script
    # an empty queue: each worker exits after its idle time, and its Slurm job with it
    wait_for(lambda: not _in_queue(tasks[0].split("_")[0]), 120, "the idle workers to exit")
    assert all("nothing to claim for 2 s: exiting" in cluster.log(t) for t in tasks), [cluster.log(t) for t in tasks]


def test_slurm_workers_claim_and_finish_a_smoke_sweep_each_job_once(cluster):
    db = cluster.database
    port = _free_port()
    serve = subprocess.Popen([sys.executable, "-m", "dualarm.cli", "serve", "--port", str(port), "--workers", "0"],
                             env=cluster.environ, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    try:
        base = f"http://127.0.0.1:{port}"
        wait_for(lambda: _get(base, "/api/health"), 60, "the API")
        sweep = _post(base, "/api/sweeps", {"base": SMOKE, "grid": {"seed": [0, 1, 2, 3]}})
        runs = sweep["run_ids"]
        assert len(runs) == 4
        tasks = cluster.submit("--count", "2", "--time", "00:10:00", "--idle-exit-s", "5")

        def listed():
            rows = [w for w in _get(base, "/api/workers") or [] if w["slurm_job_id"]]
            return rows if len(rows) == 2 else None

        rows = wait_for(listed, 120, "both Slurm workers in GET /api/workers")
        assert sorted(w["slurm_job_id"] for w in rows) == sorted(tasks)
        assert all(w["slurm_node"] == socket.gethostname().split(".")[0] for w in rows), rows
        wait_for(lambda: all(_job(db, r).status == "succeeded" for r in runs), 480, "the sweep to finish")
        jobs = [_job(db, r) for r in runs]
        assert all(j.attempts == 1 for j in jobs), [(j.id, j.attempts) for j in jobs]  # each claimed once
        by = {w.id: w for w in _workers(db)}
        assert all(by[j.worker_id].slurm_job_id in tasks for j in jobs)
        assert all(_metric_steps(db, j.id) == [30 * k for k in range(1, 11)] for j in jobs)
        wait_for(lambda: not _in_queue(tasks[0].split("_")[0]), 120, "the workers to exit once the queue is empty")
    finally:
        serve.terminate()
        serve.wait(timeout=30)


def test_scancel_signal_term_requeues_the_run_and_another_slurm_worker_resumes_it(cluster):
    db = cluster.database
    run = _enqueue(db, seed=0, total_timesteps=1500)
    (first,) = cluster.submit("--count", "1", "--time", "00:10:00", "--idle-exit-s", "3")
    wait_for(lambda: _checkpointed_steps(cluster, run) >= 240, 240, "a checkpoint at 240 env steps or more")
    assert subprocess.run(["scancel", "--signal=TERM", first], capture_output=True).returncode == 0
    wait_for(lambda: not _in_queue(first), 120, "the signalled worker to exit")
    back = _job(db, run)
    assert back.status == "queued" and back.attempts == 0, (back.status, back.attempts, back.error)
    assert "SIGTERM received, warm stop" in cluster.log(first) and "given back to the queue" in cluster.log(first)
    (second,) = cluster.submit("--count", "1", "--time", "00:10:00", "--idle-exit-s", "3")
    wait_for(lambda: _job(db, run).status == "succeeded", 300, "the resumed run to finish")
    _assert_resumed_once(db, run, second)


def test_a_worker_at_its_time_limit_stops_warm_and_its_run_resumes_on_another(cluster):
    db = cluster.database
    # Long enough that the first worker cannot finish it within its minute (Slurm may signal up to ~30 s late: at
    # most ~90 s of training, and the smoke preset ran at ~68 env steps/s on an idle 2-core machine, so ~6000 env
    # steps), short enough that the rest fits the second worker's wait on a slow one (on CI the rest of a 20k run
    # did not finish in 840 s: under ~20/s, inferred, not measured there).
    total = 12000
    run = _enqueue(db, seed=1, total_timesteps=total)
    # One minute, the warning a second before it: the SIGTERM comes at the limit (Slurm enforces limits on a
    # ~30 s tick), and KillWait (60 s in scripts/slurm_local.sh) leaves the warm stop its time before a SIGKILL.
    (first,) = cluster.submit("--count", "1", "--time", "1", "--signal-lead-s", "1", "--idle-exit-s", "3")
    wait_for(lambda: not _in_queue(first), 240, "the time-limited worker to end")
    back = _job(db, run)
    assert back.status == "queued" and back.attempts == 0 and 0 < back.timesteps_done < total, (back.status, back.attempts, back.error)
    assert "SIGTERM received, warm stop" in cluster.log(first), cluster.log(first)
    assert _job_state(first) in ("TIMEOUT", "COMPLETED")
    (second,) = cluster.submit("--count", "1", "--time", "00:15:00", "--idle-exit-s", "3")
    # up to the second worker's own limit
    wait_for(lambda: _job(db, run).status == "succeeded", 840, "the resumed run to finish")
    _assert_resumed_once(db, run, second, total=total)


def _assert_resumed_once(db, run: int, second: str, total: int = 1500) -> None:
    r = _job(db, run)
    assert r.attempts == 1 and r.result["env_steps"] == total and r.result["resumed_from_env_steps"] > 0, r.result
    steps = _metric_steps(db, run)
    assert steps == sorted(set(steps)) and total - 30 < steps[-1] <= total  # each episode once, in order
    by = {w.id: w for w in _workers(db)}
    assert by[r.worker_id].slurm_job_id == second  # finished by the second Slurm worker


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(base: str, path: str):
    try:
        with urllib.request.urlopen(base + path, timeout=10) as resp:
            return json.loads(resp.read())
    except OSError:
        return None


def _post(base: str, path: str, body: dict):
    req = urllib.request.Request(base + path, method="POST", data=json.dumps(body).encode(), headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as resp:
        return json.loads(resp.read())
