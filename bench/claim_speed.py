"""Claim throughput of the queue: trivial jobs (claim, then complete), 1, 4 and 8 consumer processes, on SQLite
and on PostgreSQL, in one run.

    .venv/bin/python bench/claim_speed.py [--jobs 2000] [--postgres postgresql+psycopg://postgres@127.0.0.1:5432/test]

Each consumer is a spawned process with its own engine running storage.queue.claim + complete until the queue
is empty (one job per claim, no batching), as a worker does. jobs/s = jobs / (time from the start barrier to
the last consumer's exit).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import tempfile
import time
import uuid

from sqlalchemy import create_engine, insert, text
from sqlalchemy.engine import make_url

from storage import queue
from storage.db import Database
from storage.models import Job, utcnow


def consume(url: str, name: str, barrier, counts) -> None:
    db = Database(url, migrate=False)
    barrier.wait()
    n = 0
    while True:
        job = queue.claim(db, name, 60)
        if job is None:
            break
        queue.complete(db, job.id, name, None)
        n += 1
    counts[name] = n
    db.dispose()


def run(url: str, jobs: int, consumers: int) -> float:
    db = Database(url)
    now = utcnow()
    with db.transaction() as s:
        s.execute(text("DELETE FROM jobs"))
        s.execute(insert(Job), [{"kind": "train", "status": "queued", "config": {}, "priority": 0, "attempts": 0, "max_attempts": 3,
                                 "available_at": now, "created_at": now, "updated_at": now, "cancel_requested": False,
                                 "timesteps_done": 0} for _ in range(jobs)])
    db.dispose()
    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(consumers + 1)
    counts = ctx.Manager().dict()
    procs = [ctx.Process(target=consume, args=(url, f"c{i}", barrier, counts)) for i in range(consumers)]
    for p in procs:
        p.start()
    barrier.wait()
    start = time.perf_counter()
    for p in procs:
        p.join()
    elapsed = time.perf_counter() - start
    assert sum(counts.values()) == jobs, dict(counts)
    return jobs / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--jobs", type=int, default=2000)
    parser.add_argument("--postgres", default=os.environ.get("DUALARM_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"))
    args = parser.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cpus, python {platform.python_version()}; {args.jobs} trivial jobs, one per claim")
    admin = create_engine(args.postgres, isolation_level="AUTOCOMMIT")
    name = f"dualarm_bench_{uuid.uuid4().hex[:8]}"
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    pg_url = make_url(args.postgres).set(database=name).render_as_string(hide_password=False)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            backends = {"sqlite": f"sqlite:///{tmp}/bench.db", "postgresql": pg_url}
            print(f"{'backend':<12}{'consumers':>10}{'jobs/s':>10}")
            for backend, url in backends.items():
                for consumers in (1, 4, 8):
                    print(f"{backend:<12}{consumers:>10}{run(url, args.jobs, consumers):>10.0f}", flush=True)
    finally:
        with admin.connect() as c:
            c.execute(text(f"SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = '{name}' AND pid <> pg_backend_pid()"))
            c.execute(text(f'DROP DATABASE IF EXISTS "{name}"'))
        admin.dispose()


if __name__ == "__main__":
    main()
