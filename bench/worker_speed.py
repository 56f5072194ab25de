"""The queue and worker: training throughput through a worker, metric ingestion into SQLite, memory.

    .venv/bin/python bench/worker_speed.py [--part throughput|ingest|memory|all] [--steps 3000] [--repeats 2]

- throughput: the same training config (fast preset, evaluation pushed past the budget) run by the bare
  training function in this process (metrics to a JSON-lines file) and as a queued job through a
  `dualarm worker` process (metrics to the database, lease heartbeats, a spawned job process), alternated
  (bare, worker, worker, bare, ...). Env steps/s are over the training function's own wall time (its
  counters, the same clock in both); the job's whole time from enqueue to `succeeded` (process spawn,
  imports, migrations check) is printed beside it.
- ingest: 4 processes, each the real database metric sink of one job, writing points as fast as they can
  for a few seconds into one SQLite file (WAL, BEGIN IMMEDIATE): sustained points/s and transactions/s.
- memory: peak RSS of a `paper`-preset training process with its 800k-transition HER buffer touched in full
  (as it is once full), and of an idle worker process (which never imports torch).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _config(steps: int):
    from jobs.config import TrainConfig

    return TrainConfig(
        action_space="cartesian_impedance", clearance_mm=2.0, seed=0, preset="fast", total_timesteps=steps,
        overrides={"eval_every_epochs": 10**9},
    )


def bare_run(steps: int) -> float:
    from worker.training.train import train

    with tempfile.TemporaryDirectory() as tmp:
        result = train(_config(steps), Path(tmp) / "run", device="cpu", torch_threads=1)
    return result.env_steps / result.wall_time_s


def worker_run(steps: int) -> tuple[float, float]:
    from storage.db import Database
    from storage.queue import get_job
    from storage.enqueue import enqueue_training

    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "DUALARM_DATA_DIR": tmp, "DUALARM_TORCH_THREADS": "1", "DUALARM_DEVICE": "cpu"}
        db = Database(f"sqlite:///{Path(tmp) / 'dualarm.db'}")
        job = enqueue_training(db, _config(steps))
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "dualarm.cli", "worker", "--exit-when-idle"], env=env, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        whole = time.perf_counter() - start
        done = get_job(db, job.id)
        db.dispose()
        assert done.status == "succeeded", done.error
        return done.result["env_steps"] / done.result["wall_time_s"], whole


def throughput(steps: int, repeats: int) -> None:
    print(f"throughput: fast preset, cartesian_impedance, {steps} env steps per run, no evaluation, 1 torch thread")
    bare, work, wholes = [], [], []
    for i in range(repeats):
        order = ("bare", "worker") if i % 2 == 0 else ("worker", "bare")
        for name in order:
            if name == "bare":
                bare.append(bare_run(steps))
                print(f"  bare function   {bare[-1]:7.1f} env steps/s")
            else:
                rate, whole = worker_run(steps)
                work.append(rate)
                wholes.append(whole)
                print(f"  through worker  {rate:7.1f} env steps/s   (whole job {whole:.1f} s, {steps / whole:.1f} env steps/s)")
    b, w = sum(bare) / len(bare), sum(work) / len(work)
    ratio = w / b
    print(f"  mean: bare {b:.1f}, worker {w:.1f} env steps/s; ratio {ratio:.3f} (goal >= 0.95): {'met' if ratio >= 0.95 else 'NOT met'}")


def _ingest_proc(url: str, job_id: int, seconds: float, out: str) -> None:
    from storage.db import Database
    from worker.db_sink import DatabaseMetricSink
    from worker.training.sinks import MetricPoint

    db = Database(url, migrate=False)
    sink = DatabaseMetricSink(db, job_id)
    start = time.perf_counter()
    n = 0
    while time.perf_counter() - start < seconds:
        batch = [MetricPoint("train/episode_length", 200.0, n + k + 1, n + k + 1, 0.0) for k in range(100)]
        sink.write(batch)
        n += len(batch)
    sink.flush()
    elapsed = time.perf_counter() - start
    Path(out).write_text(json.dumps({"points": n, "seconds": elapsed, "transactions": sink.transactions}))
    db.dispose()


def ingest(seconds: float) -> None:
    from storage.db import Database
    from storage.enqueue import enqueue_training

    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'dualarm.db'}"
        db = Database(url)
        ids = [enqueue_training(db, {"action_space": "joint_position", "clearance_mm": 2, "seed": s, "preset": "smoke"}).id for s in range(4)]
        ctx = mp.get_context("spawn")
        outs = [str(Path(tmp) / f"out{i}.json") for i in range(4)]
        procs = [ctx.Process(target=_ingest_proc, args=(url, ids[i], seconds, outs[i])) for i in range(4)]
        for p in procs:
            p.start()
        for p in procs:
            p.join()
        reports = [json.loads(Path(o).read_text()) for o in outs]
        with db.engine.connect() as c:
            stored = c.exec_driver_sql("SELECT count(*) FROM metric_points").scalar()
        db.dispose()
    points = sum(r["points"] for r in reports)
    elapsed = max(r["seconds"] for r in reports)
    tx = sum(r["transactions"] for r in reports)
    print(f"ingest: 4 processes x 1 job each, real DatabaseMetricSink (flush every 2 s or 1000 points), {seconds:.0f} s")
    print(f"  {points} points stored ({stored} rows), {points / elapsed:,.0f} points/s sustained, {tx / elapsed:.1f} transactions/s")
    print("  a fast-preset training job makes ~3 points per 200-step episode: ~1 point/s")


def _touch_paper_buffer() -> None:
    import numpy as np

    from jobs.config import TrainConfig
    from worker.training.train import build_model, make_env

    config = TrainConfig(action_space="joint_position", clearance_mm=2.0, seed=0, preset="paper")
    preset = config.resolved_preset()
    env = make_env(config, preset)
    model = build_model(config, preset, env, "cpu")
    rb = model.replay_buffer
    nbytes = 0
    for arrays in (rb.observations, rb.next_observations):
        for arr in arrays.values():
            arr.fill(1.0)
            nbytes += arr.nbytes
    for name in ("actions", "rewards", "dones", "timeouts", "ep_start", "ep_length"):
        arr = getattr(rb, name, None)
        if isinstance(arr, np.ndarray):
            arr.fill(1)
            nbytes += arr.nbytes
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"  paper-preset training process, {rb.buffer_size} transitions touched: buffer arrays {nbytes / 2**20:,.0f} MiB, peak RSS {peak_mib:,.0f} MiB")


def memory() -> None:
    print("memory:")
    subprocess.run([sys.executable, __file__, "--part", "_paper_buffer"], check=True)
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "DUALARM_DATA_DIR": tmp, "DUALARM_POLL_S": "0.2"}
        p = subprocess.Popen([sys.executable, "-m", "dualarm.cli", "worker"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(8)
        status = Path(f"/proc/{p.pid}/status").read_text()
        p.terminate()
        p.wait()
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    hwm = int(fields["VmHWM"].split()[0]) / 1024
    rss = int(fields["VmRSS"].split()[0]) / 1024
    print(f"  idle worker process: RSS {rss:.0f} MiB, peak {hwm:.0f} MiB (goal < 300 MB): {'met' if hwm * 1.048576 < 300 else 'NOT met'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", default="all", choices=["all", "throughput", "ingest", "memory", "_paper_buffer"])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=2, help="runs of each side in the throughput part")
    parser.add_argument("--ingest-seconds", type=float, default=10.0)
    args = parser.parse_args()
    if args.part == "_paper_buffer":
        _touch_paper_buffer()
        return
    print(f"machine: {platform.machine()}, {os.cpu_count()} cpus, python {platform.python_version()}")
    if args.part in ("all", "throughput"):
        throughput(args.steps, args.repeats)
    if args.part in ("all", "ingest"):
        ingest(args.ingest_seconds)
    if args.part in ("all", "memory"):
        memory()


if __name__ == "__main__":
    main()
