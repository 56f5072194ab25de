"""API under load: 10,000 runs in the database, one run with 100,000 metric points, 50 concurrent clients.

    .venv/bin/python bench/api_load.py [--runs 10000] [--points 100000] [--clients 50] [--seconds 10]
                                       [--warmup 1] [--writes-per-s 0,2] [--processes 1,2]

Starts `dualarm serve --workers 0` (a real uvicorn server) on a temporary data dir, measures its start-up time
(process start to the first healthy answer), then per endpoint runs the clients for a bounded time and prints
p50 / p99 latency and requests/s, the CPU the server and the clients used, and the server's peak RSS.

The clients: one asyncio task each, a keep-alive HTTP/1.1 connection each, closed loop (the next request as
soon as the answer is read), all in this process on loopback. The first ``--warmup`` seconds of each endpoint
run but are not counted (new connections, the first cache fill). They share the machine's cores with the
server: on a 2-core box the clients take part of its CPU (printed).

``--writes-per-s``: the same load while a writer changes the long run the way a training worker does (one
transaction per write: a metric point and the run's progress), invalidating the cached pages and series it
touches; 0 is a database nobody writes to.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import http.client
import itertools
import os
import resource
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
from storage.queue import set_progress
from jobs.validation import validate_train_config
from jobs.vocabulary import JobStatus

STATUSES = tuple(s.value for s in JobStatus)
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


async def _client(port: int, request: bytes, start_counting: float, stop: float, latencies: list[float], errors: list[str]) -> None:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        while True:
            t0 = time.perf_counter()
            if t0 >= stop:
                return
            writer.write(request)
            head = await reader.readuntil(b"\r\n\r\n")
            lines = head.split(b"\r\n")
            length = next((int(line.split(b":", 1)[1]) for line in lines if line[:15].lower() == b"content-length:"), None)
            if length is None:
                errors.append("a response without Content-Length")
                return
            await reader.readexactly(length)
            if t0 >= start_counting:
                latencies.append(time.perf_counter() - t0)
                if not lines[0].startswith(b"HTTP/1.1 200"):
                    errors.append(lines[0].decode(errors="replace"))
    finally:
        writer.close()


def load(port: int, path: str, clients: int, seconds: float, warmup: float) -> tuple[list[float], list[str]]:
    request = f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode()
    latencies: list[float] = []
    errors: list[str] = []

    async def run() -> None:
        begin = time.perf_counter()
        await asyncio.gather(*(_client(port, request, begin + warmup, begin + warmup + seconds, latencies, errors) for _ in range(clients)))

    asyncio.run(run())
    return latencies, errors


class Writer(threading.Thread):
    """What a training worker does to the database: a metric point and the run's progress per transaction."""

    steps = itertools.count(10_000_000, 10)  # beyond the seeded points; shared by the writers of all rounds

    def __init__(self, url: str, job_id: int, per_s: float) -> None:
        super().__init__(daemon=True)
        self.db, self.job_id, self.period = Database(url, migrate=False), job_id, 1.0 / per_s
        self.writes = 0
        self.halt = threading.Event()

    def run(self) -> None:
        while not self.halt.wait(self.period):
            step = next(self.steps)
            with self.db.transaction() as s:
                s.execute(insert(MetricPoint).values(job_id=self.job_id, name="eval/success_rate", env_steps=step,
                                                     epoch=step // 10, wall_time_s=0.0, value=0.5))
                set_progress(s, self.job_id, timesteps_done=step)
            self.writes += 1

    def stop(self) -> None:
        self.halt.set()
        self.join()
        self.db.dispose()


def cpu_s(pids: list[int]) -> float:
    ticks = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / ticks  # utime + stime
        except (OSError, IndexError):
            pass
    return total


def own_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def rss_mib(pid: int) -> tuple[float, float]:
    fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line)
    return int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024


def children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(stat.parent.name))
        except (OSError, ValueError):
            pass
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=10_000)
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--seconds", type=float, default=10.0, help="counted seconds per endpoint")
    parser.add_argument("--warmup", type=float, default=1.0, help="uncounted seconds per endpoint before them")
    parser.add_argument("--processes", default="1,2", help="API processes (DUALARM_API_PROCESSES) to measure, in turn")
    parser.add_argument("--writes-per-s", default="0,2", help="writer rates to measure, in turn (0: no writer)")
    args = parser.parse_args()
    sys.stdout.reconfigure(line_buffering=True)  # each row as it is measured, also into a pipe or a log
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'dualarm.db'}"
        t0 = time.perf_counter()
        big = seed_database(url, args.runs, args.points)
        print(f"seeded {args.runs} runs and {args.points} metric points of run {big} in {time.perf_counter() - t0:.1f} s")
        for label, path in endpoints(big).items():
            print(f"  {label:<24}GET {path}")
        print(f"{args.clients} clients (asyncio, keep-alive, closed loop), {args.warmup:g} s warm-up + {args.seconds:g} s counted "
              f"per endpoint; {os.cpu_count()} cpus shared by clients and server; goal p99 < 100 ms")
        summary = []
        for processes in [int(p) for p in args.processes.split(",")]:
            summary += measure(args, tmp, url, big, processes)
        print("\nsummary (p99 ms per endpoint):")
        for processes, rate, path, rps, p99 in summary:
            print(f"  {processes} process(es), {rate:g} writes/s  {path:<24} {rps:>6.0f} req/s  p99 {p99:6.1f}  "
                  f"{'met' if p99 < 100 else 'NOT met'}")


def endpoints(big: int) -> dict[str, str]:
    return {"health": "/api/health", "runs": "/api/runs?limit=50",
            "runs filtered, sorted": "/api/runs?limit=50&status=succeeded&action_space=joint_position&sort=-latest_success_rate",
            "series 100k -> 500": f"/api/runs/{big}/metrics?name=eval/success_rate&max_points=500"}


def measure(args, tmp: str, url: str, big: int, processes: int) -> list[tuple]:
    port = free_port()
    env = {**os.environ, "DUALARM_DATA_DIR": tmp, "DUALARM_PORT": str(port), "DUALARM_WORKERS": "0", "DUALARM_VISER_PORT": "0",
           "DUALARM_API_PROCESSES": str(processes)}
    server = subprocess.Popen([sys.executable, "-m", "dualarm.cli", "serve"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rows = []
    try:
        startup = wait_healthy(port)
        pids = [server.pid, *children(server.pid)]
        print(f"\n--- {processes} API process(es): start-up (process start to a healthy answer) {startup:.2f} s; "
              f"RSS {', '.join(f'{rss_mib(p)[0]:.0f}' for p in pids)} MiB")
        print(f"{'endpoint':<24}{'writes/s':>9}{'req/s':>8}{'p50 ms':>8}{'p99 ms':>8}{'server cpu':>11}{'client cpu':>11}{'errors':>7}")
        for rate in [float(r) for r in args.writes_per_s.split(",")]:
            for label, path in endpoints(big).items():
                writer = Writer(url, big, rate) if rate > 0 else None
                if writer:
                    writer.start()
                server_cpu, client_cpu, wall = cpu_s(pids), own_cpu_s(), time.perf_counter()
                lat, errors = load(port, path, args.clients, args.seconds, args.warmup)
                server_cpu, client_cpu = cpu_s(pids) - server_cpu, own_cpu_s() - client_cpu
                wall = time.perf_counter() - wall
                writes = 0
                if writer:
                    writer.stop()
                    writes = writer.writes
                lat_ms = np.array(lat) * 1000
                p50, p99 = np.percentile(lat_ms, 50), np.percentile(lat_ms, 99)
                print(f"{label:<24}{writes / wall:>9.1f}{len(lat) / args.seconds:>8.0f}{p50:>8.1f}{p99:>8.1f}"
                      f"{server_cpu / wall:>10.0%} {client_cpu / wall:>10.0%}{len(errors):>7}")
                if errors:
                    print(f"   first error: {errors[0]}")
                rows.append((processes, rate, label, len(lat) / args.seconds, p99))
        peaks = [rss_mib(p)[1] for p in pids]
        print(f"peak RSS per server process after the load: {', '.join(f'{p:.0f}' for p in peaks)} MiB (goal < 250 MB each): "
              f"{'met' if max(peaks) * 1.048576 < 250 else 'NOT met'}")
        # the cost of one downsampling of the 100k points whose body is not cached (a new max_points each time;
        # the raw series the service keeps in memory is, after the first)
        times = []
        for mp_ in range(400, 420):
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
            t = time.perf_counter()
            c.request("GET", f"/api/runs/{big}/metrics?name=eval/success_rate&max_points={mp_}")
            c.getresponse().read()
            times.append((time.perf_counter() - t) * 1000)
            c.close()
        print(f"downsampling 100k points, body uncached (one client): median {np.median(times):.1f} ms")
    finally:
        server.terminate()
        server.wait()
    return rows


if __name__ == "__main__":
    main()
