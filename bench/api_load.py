"""API under load: 10,000 runs in the database, one run with 100,000 metric points, 50 concurrent clients.

    .venv/bin/python bench/api_load.py [--runs 10000] [--points 100000] [--clients 50] [--seconds 10]

Starts `dualarm serve --workers 0` (a real uvicorn server) on a temporary data dir, measures its start-up time
(process start to the first healthy answer), then for each endpoint runs the clients (threads, keep-alive
HTTP/1.1 connections, all on loopback on this same machine) for a bounded time and prints p50 / p99 latency
and requests/s, and the server's RSS (peak) after the load. The clients share the machine's cores with the
server: on a 2-core box they take part of its CPU.
"""

from __future__ import annotations

import argparse
import datetime as dt
import http.client
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from sqlalchemy import insert

from storage.db import Database
from storage.models import Job, MetricPoint
from worker.jobs import validate_train_config

STATUSES = ("queued", "running", "succeeded", "failed", "cancelled")
SPACES = ("joint_position", "cartesian_impedance", "variable_impedance")


def seed_database(url: str, n_runs: int, n_points: int) -> int:
    db = Database(url)
    now = dt.datetime.now(dt.timezone.utc)
    rows = []
    for i in range(n_runs):
        cfg = validate_train_config({"action_space": SPACES[i % 3], "clearance_mm": (2.0, 0.5)[i % 2], "seed": i % 4, "preset": "fast"})
        rows.append({"kind": "train", "status": STATUSES[i % 5], "config": cfg.model_dump(mode="json"), "action_space": cfg.action_space,
                     "clearance_mm": cfg.clearance_mm, "seed": cfg.seed, "preset": cfg.preset, "total_timesteps": 200_000,
                     "timesteps_done": (i * 37) % 200_000, "latest_success_rate": (i % 11) / 10, "created_at": now,
                     "updated_at": now, "available_at": now, "priority": 0, "attempts": 1, "max_attempts": 3,
                     "cancel_requested": False})
    with db.transaction() as s:
        s.execute(insert(Job), rows)
    big = n_runs  # the last run gets the long series
    values = np.clip(np.cumsum(np.random.default_rng(0).normal(0, 0.01, n_points)), 0, 1)
    with db.transaction() as s:
        for start in range(0, n_points, 20_000):
            s.execute(insert(MetricPoint), [{"job_id": big, "name": "eval/success_rate", "env_steps": (k + 1) * 10, "epoch": k + 1,
                                             "wall_time_s": float(k), "value": float(values[k])}
                                            for k in range(start, min(n_points, start + 20_000))])
    db.dispose()
    return big


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_healthy(port: int, timeout: float = 60.0) -> float:
    start = time.perf_counter()
    while time.perf_counter() - start < timeout:
        try:
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=2)
            c.request("GET", "/api/health")
            if c.getresponse().status == 200:
                return time.perf_counter() - start
        except OSError:
            pass
        time.sleep(0.05)
    raise RuntimeError("server did not become healthy")


def load(port: int, path: str, clients: int, seconds: float) -> tuple[list[float], int]:
    latencies: list[list[float]] = [[] for _ in range(clients)]
    errors = [0] * clients
    stop = time.perf_counter() + seconds

    def client(i: int) -> None:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        while time.perf_counter() < stop:
            t0 = time.perf_counter()
            try:
                conn.request("GET", path)
                resp = conn.getresponse()
                resp.read()
                if resp.status != 200:
                    errors[i] += 1
            except (OSError, http.client.HTTPException):
                errors[i] += 1
                conn.close()
                conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
                continue
            latencies[i].append(time.perf_counter() - t0)
        conn.close()

    threads = [threading.Thread(target=client, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return [x for lat in latencies for x in lat], sum(errors)


def rss_mib(pid: int) -> tuple[float, float]:
    fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line)
    return int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=10_000)
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--processes", default="1,2", help="API processes (DUALARM_API_PROCESSES) to measure, in turn")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'dualarm.db'}"
        t0 = time.perf_counter()
        big = seed_database(url, args.runs, args.points)
        print(f"seeded {args.runs} runs and {args.points} metric points of run {big} in {time.perf_counter() - t0:.1f} s")
        for processes in [int(p) for p in args.processes.split(",")]:
            measure(args, tmp, big, processes)


def measure(args, tmp: str, big: int, processes: int) -> None:
    port = free_port()
    env = {**os.environ, "DUALARM_DATA_DIR": tmp, "DUALARM_PORT": str(port), "DUALARM_WORKERS": "0", "DUALARM_VISER_PORT": "0",
           "DUALARM_API_PROCESSES": str(processes)}
    server = subprocess.Popen([sys.executable, "-m", "app.cli", "serve"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        startup = wait_healthy(port)
        print(f"--- {processes} API process(es): start-up (process start to a healthy answer) {startup:.2f} s; RSS of serve {rss_mib(server.pid)[0]:.0f} MiB")
        print(f"{args.clients} clients, {args.seconds:.0f} s per endpoint, {os.cpu_count()} cpus shared by clients and server")
        print(f"{'endpoint':<70}{'req/s':>8}{'p50 ms':>9}{'p99 ms':>9}{'errors':>8}")
        for path in ("/api/health", "/api/runs?limit=50",
                     "/api/runs?limit=50&status=succeeded&action_space=joint_position&sort=-latest_success_rate",
                     f"/api/runs/{big}/metrics?name=eval/success_rate&max_points=500"):
            lat, errors = load(port, path, args.clients, args.seconds)
            lat_ms = np.array(lat) * 1000
            print(f"{path:<70}{len(lat) / args.seconds:>8.0f}{np.percentile(lat_ms, 50):>9.1f}{np.percentile(lat_ms, 99):>9.1f}{errors:>8}")
        pids = [server.pid, *children(server.pid)]
        peaks = [rss_mib(p)[1] for p in pids]
        print(f"peak RSS per server process after the load: {', '.join(f'{p:.0f}' for p in peaks)} MiB (goal < 250 MB each): "
              f"{'met' if max(peaks) * 1.048576 < 250 else 'NOT met'}")
        # the uncached cost of one downsampling query over the 100k points (a new max_points each time)
        times = []
        for mp_ in range(400, 420):
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
            t = time.perf_counter()
            c.request("GET", f"/api/runs/{big}/metrics?name=eval/success_rate&max_points={mp_}")
            c.getresponse().read()
            times.append((time.perf_counter() - t) * 1000)
            c.close()
        print(f"downsampling 100k points uncached (one client): median {np.median(times):.1f} ms")
    finally:
        server.terminate()
        server.wait()


def children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(stat.parent.name))
        except (OSError, ValueError):
            pass
    return out


if __name__ == "__main__":
    main()
