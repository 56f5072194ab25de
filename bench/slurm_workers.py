"""N Slurm workers over a 2N-run smoke sweep: each run claimed once, and the time from submission to the first claim.

    .venv/bin/python bench/slurm_workers.py [--workers 2] [--cpus-per-task 1]

Needs a Slurm cluster (``scripts/slurm_local.sh`` makes a single-node one) and a PostgreSQL server where this
user may create a database (``DUALARM_TEST_POSTGRES_URL``, default postgresql+psycopg://postgres@127.0.0.1:5432/test).
Queues 2N smoke runs (cartesian_impedance, 2 mm, seeds 0..2N-1) in a fresh database, submits N workers with
``dualarm workers slurm``, and prints: the time from the submission to each worker's registration and to the
first claim; the time to the last run's end; per run its attempts (1: claimed once) and which Slurm job ran it;
whether every run's episode points came once. Drops the database afterwards.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

from sqlalchemy import create_engine, select, text
from sqlalchemy.engine import make_url

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from storage.enqueue import enqueue_training  # noqa: E402
from storage.db import Database  # noqa: E402
from storage.models import Job, MetricPoint, Worker  # noqa: E402

ADMIN = os.environ.get("DUALARM_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")


def _since(at: dt.datetime, t0: dt.datetime) -> float:
    """Seconds from ``t0`` (aware) to ``at`` (the database's UTC time, naive or aware)."""
    return ((at if at.tzinfo else at.replace(tzinfo=dt.timezone.utc)) - t0).total_seconds()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--cpus-per-task", type=int, default=1)
    parser.add_argument("--timeout-s", type=float, default=1200)
    args = parser.parse_args()
    name = f"dualarm_bench_{uuid.uuid4().hex[:10]}"
    admin = create_engine(ADMIN, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    url = make_url(ADMIN).set(database=name).render_as_string(hide_password=False)
    tmp = Path(tempfile.mkdtemp(prefix="dualarm-slurm-bench-"))
    db = Database(url)
    array = None
    try:
        runs = [enqueue_training(db, {"action_space": "cartesian_impedance", "clearance_mm": 2.0, "preset": "smoke", "seed": s}).id
                for s in range(2 * args.workers)]
        env = {**os.environ, "DUALARM_DATABASE_URL": url, "DUALARM_DATA_DIR": str(tmp / "data"),
               "DUALARM_ARTIFACTS_DIR": str(tmp / "shared"), "DUALARM_POLL_S": "0.2", "DUALARM_HEARTBEAT_S": "1"}
        submitted_at = dt.datetime.now(dt.timezone.utc)
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "dualarm.cli", "workers", "slurm", "--local-database", "--count", str(args.workers),
                               "--cpus-per-task", str(args.cpus_per_task), "--time", "00:30:00", "--idle-exit-s", "5",
                               "--log-dir", str(tmp / "logs")], env=env, capture_output=True, text=True)
        submit_s = time.monotonic() - t0
        if proc.returncode != 0:
            print(proc.stderr, file=sys.stderr)
            return 1
        array = proc.stdout.split("array ")[1].split(":")[0]
        print(f"{proc.stdout.strip()}\n  sbatch answered in {submit_s:.2f} s")
        end = time.monotonic() + args.timeout_s
        while time.monotonic() < end:
            with db.read() as s:
                done = s.scalar(select(Job).where(Job.id.in_(runs), Job.status.not_in(["succeeded", "failed"])).limit(1)) is None
            if done:
                break
            time.sleep(1.0)
        wall_s = time.monotonic() - t0
        with db.read() as s:
            jobs = list(s.scalars(select(Job).where(Job.id.in_(runs)).order_by(Job.id)))
            workers = {w.id: w for w in s.scalars(select(Worker))}
            points = {j.id: list(s.scalars(select(MetricPoint.env_steps).where(
                MetricPoint.job_id == j.id, MetricPoint.name == "train/episode_success").order_by(MetricPoint.id))) for j in jobs}
        registered = sorted(_since(w.started_at, submitted_at) for w in workers.values())
        first_claim = min(_since(j.started_at, submitted_at) for j in jobs if j.started_at)
        print(f"  {len(workers)} workers registered at {', '.join(f'{r:.1f}' for r in registered)} s after submission "
              f"(Slurm job ids {', '.join(sorted(w.slurm_job_id or '-' for w in workers.values()))})")
        print(f"  first claim {first_claim:.1f} s after submission; all {len(jobs)} runs ended {wall_s:.0f} s after submission")
        for j in jobs:
            w = workers.get(j.worker_id)
            once = points[j.id] == sorted(set(points[j.id]))
            print(f"  run {j.id}: {j.status}, attempts {j.attempts}, Slurm job {w.slurm_job_id if w else '-'}, "
                  f"{len(points[j.id])} episode points, each once: {once}")
        claimed_once = sum(j.status == "succeeded" and j.attempts == 1 for j in jobs)
        print(f"  claimed once and succeeded: {claimed_once}/{len(jobs)}")
        return 0 if claimed_once == len(jobs) else 1
    finally:
        if array:
            subprocess.run(["scancel", array], capture_output=True)
            for _ in range(120):
                if not subprocess.run(["squeue", "-h", "-j", array], capture_output=True, text=True).stdout.strip():
                    break
                time.sleep(0.5)
        db.dispose()
        with admin.connect() as c:
            c.execute(text(f"SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = '{name}' AND pid <> pg_backend_pid()"))
            c.execute(text(f'DROP DATABASE IF EXISTS "{name}"'))
        admin.dispose()


if __name__ == "__main__":
    sys.exit(main())
