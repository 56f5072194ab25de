"""The fault campaign: real faults against a real service on loopback addresses, with the figures that say
what survived them (docs/RELIABILITY.md).

    python bench/fault_campaign.py [--only api,workers,serve,postgres,disk] [--quick] [--out FILE.json]

Phases (each bounded in count and time, each in its own temporary data directory):

- ``api``: clients submit runs while the API (``dualarm serve``, no workers) is killed every few seconds,
  SIGKILL and SIGTERM alternately. Every client retries a request whose answer it lost, as HTTP client
  libraries do: once with an ``Idempotency-Key`` (the figures that matter: 0 lost acknowledged submissions,
  0 duplicates) and once without one (the control: what the keys prevent).
- ``workers``: a sweep of smoke runs while hand-started ``dualarm worker`` processes are SIGKILLed in a loop
  and replaced: every run succeeds exactly once, no metric step stored twice, the resumed ones counted.
- ``serve``: ``kill -9`` of ``dualarm serve`` while its worker trains: how long until no process it started is
  alive, and whether the job went back to the queue.
- ``postgres``: a PostgreSQL cluster of the campaign's own (``initdb`` on a free loopback port, never the
  machine's server) restarted under a running API, two workers and submitting clients: the runs that were
  training finish without losing an attempt, the workers are the same processes, nothing is lost.
- ``disk``: the data directory on a small tmpfs (root only), full and then read-only: writes answered 503 with
  the reason, reads still served, nothing half-written; and a run whose artifact disk is full fails with
  the reason and leaves no partial file.

A phase that cannot run here (no ``initdb``, not root) is reported as skipped with the reason.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from dualarm.supervision import alive, children_of, descendants  # noqa: E402 - the process tree, from /proc
PY = sys.executable
SMOKE = {"action_space": "cartesian_impedance", "clearance_mm": 2, "preset": "smoke"}
TERMINAL = ("succeeded", "failed", "cancelled")


# --- processes and HTTP --------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def call(base: str, method: str, path: str, body=None, headers=None, timeout: float = 10.0):
    """(status, decoded body); a connection error raises OSError (as urllib's URLError)."""
    data = json.dumps(body).encode() if body is not None else None
    req = urllib.request.Request(base + path, data=data, method=method,
                                 headers={"Content-Type": "application/json", **(headers or {})})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as resp:
            raw, status = resp.read(), resp.status
    except urllib.error.HTTPError as exc:
        raw, status = exc.read(), exc.code
    try:
        return status, json.loads(raw or b"null")
    except ValueError:
        return status, raw.decode(errors="replace")


def wait_healthy(base: str, timeout: float = 60.0) -> float:
    start = time.monotonic()
    while time.monotonic() - start < timeout:
        try:
            if call(base, "GET", "/api/health", timeout=2)[0] == 200:
                return time.monotonic() - start
        except OSError:
            pass
        time.sleep(0.1)
    raise RuntimeError(f"{base} not healthy after {timeout:.0f} s")


class Service:
    """``dualarm serve`` (or any ``dualarm`` command) on a data directory, logging to a file."""

    def __init__(self, workdir: Path, env: dict[str, str], args=("serve",), log_name="serve.log") -> None:
        self.workdir, self.env, self.args = workdir, env, list(args)
        self.log = open(workdir / log_name, "a")
        self.proc: subprocess.Popen | None = None

    def start(self) -> subprocess.Popen:
        self.proc = subprocess.Popen([PY, "-m", "dualarm.cli", *self.args], env=self.env, cwd=ROOT,
                                     stdout=self.log, stderr=subprocess.STDOUT)
        return self.proc

    def stop(self, sig=signal.SIGTERM, timeout: float = 90.0) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def service_env(data_dir: Path, port: int, **extra) -> dict[str, str]:
    env = {**os.environ, "DUALARM_DATA_DIR": str(data_dir), "DUALARM_PORT": str(port), "DUALARM_HOST": "127.0.0.1",
           "DUALARM_WORKERS": "0", "DUALARM_VISER_PORT": "0", "PYTHONUNBUFFERED": "1"}
    env.pop("DUALARM_DATABASE_URL", None), env.pop("DUALARM_ARTIFACTS_DIR", None), env.pop("DUALARM_API_TOKEN", None)
    env.update({f"DUALARM_{k.upper()}": str(v) for k, v in extra.items()})
    return env


def stored_jobs(database_url: str, kind: str = "train") -> list:
    from sqlalchemy import select

    from storage.db import Database
    from storage.models import Job

    db = Database(database_url, migrate=False)
    try:
        with db.read() as s:
            return list(s.scalars(select(Job).where(Job.kind == kind).order_by(Job.id)))
    finally:
        db.dispose()


# --- submitting clients ---------------------------------------------------------------------------


class Submitters:
    """``n`` client threads posting runs, each retrying a request whose answer it lost (a connection error or a
    503) until it is acknowledged; with ``keys`` every request carries an ``Idempotency-Key``, kept across its
    retries. Each body has a seed of its own, so the stored runs say which request made them."""

    def __init__(self, base: str, n: int, keys: bool, *, priority: int = 0, pause_s: float = 0.0) -> None:
        self.base, self.n, self.keys, self.priority, self.pause_s = base, n, keys, priority, pause_s
        self.stop = threading.Event()
        self.acknowledged: dict[int, int] = {}  # seed -> run id
        self.gave_up: list[int] = []
        self.counts = collections.Counter()
        self.lock = threading.Lock()
        self.threads = [threading.Thread(target=self._client, args=(i,), daemon=True) for i in range(n)]
        self.finish_by = float("inf")

    def start(self) -> None:
        for t in self.threads:
            t.start()

    def finish(self, within_s: float = 90.0) -> None:
        """Stop starting requests; the ones in flight go on until acknowledged (or ``within_s`` passes)."""
        self.finish_by = time.monotonic() + within_s
        self.stop.set()
        for t in self.threads:
            t.join(timeout=within_s + 15)

    def _client(self, i: int) -> None:
        seq = 0
        while not self.stop.is_set():
            seed = 1_000_000 * (i + 1) + seq
            seq += 1
            body = {**SMOKE, "seed": seed, "priority": self.priority, "max_attempts": 1}
            headers = {"Idempotency-Key": str(uuid.uuid4())} if self.keys else {}
            run_id = self._until_acknowledged(body, headers)
            with self.lock:
                if run_id is None:
                    self.gave_up.append(seed)
                else:
                    self.acknowledged[seed] = run_id
            if self.pause_s:
                self.stop.wait(self.pause_s)

    def _until_acknowledged(self, body, headers) -> int | None:
        while time.monotonic() < self.finish_by:
            try:
                status, out = call(self.base, "POST", "/api/runs", body, headers, timeout=10)
            except OSError:
                with self.lock:
                    self.counts["connection_errors"] += 1
                time.sleep(0.1)
                continue
            with self.lock:
                self.counts[str(status)] += 1
            if status == 201:
                return out["id"]
            if status == 503:
                time.sleep(0.2)
                continue
            return None  # an answer that a retry would not change
        return None

    def verify(self, database_url: str) -> dict:
        runs = [j for j in stored_jobs(database_url) if j.config.get("seed", 0) >= 1_000_000]
        by_seed = collections.defaultdict(list)
        for r in runs:
            by_seed[r.config["seed"]].append(r.id)
        lost = [s for s, rid in self.acknowledged.items() if rid not in by_seed.get(s, [])]
        return {
            "requests_acknowledged": len(self.acknowledged),
            "requests_given_up": len(self.gave_up),
            "answers": dict(self.counts),
            "runs_stored": len(runs),
            "lost_acknowledged": len(lost),
            "duplicates": sum(len(ids) - 1 for ids in by_seed.values()),
            "stored_without_acknowledgement": len(set(by_seed) - set(self.acknowledged)),
        }


# --- phases -----------------------------------------------------------------------------------------


def phase_api(tmp: Path, quick: bool) -> dict:
    duration, kill_every, clients = (12, 3, 4) if quick else (40, 5, 8)
    out = {"duration_s": duration, "kill_every_s": kill_every, "clients": clients}
    for keys in (True, False):
        data = tmp / ("api-keys" if keys else "api-nokeys")
        data.mkdir()
        port = free_port()
        base = f"http://127.0.0.1:{port}"
        svc = Service(data, service_env(data, port))
        svc.start()
        wait_healthy(base)
        subs = Submitters(base, clients, keys)
        subs.start()
        kills, restarts_s, end = collections.Counter(), [], time.monotonic() + duration
        sigs = [signal.SIGKILL, signal.SIGTERM]
        while time.monotonic() < end:
            time.sleep(kill_every)
            sig = sigs[sum(kills.values()) % 2]
            svc.stop(sig)
            kills[sig.name] += 1
            svc.start()
            restarts_s.append(wait_healthy(base))
        subs.finish()
        result = subs.verify(f"sqlite:///{data / 'dualarm.db'}")
        svc.stop()
        result.update(kills=dict(kills), restart_to_healthy_s_max=round(max(restarts_s), 2))
        out["with_keys" if keys else "without_keys"] = result
    return out


def phase_workers(tmp: Path, quick: bool) -> dict:
    n_runs, n_workers, kill_every, max_kills, limit_s = (3, 2, 4, 3, 240) if quick else (6, 2, 5, 10, 480)
    data = tmp / "workers"
    data.mkdir()
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    timing = dict(lease_s=5, heartbeat_s=1, poll_s=0.3, retry_backoff_s=1)
    svc = Service(data, service_env(data, port, **timing))
    svc.start()
    wait_healthy(base)
    status, sweep = call(base, "POST", "/api/sweeps", {
        "name": "fault campaign", "base": {**SMOKE, "total_timesteps": 600}, "grid": {"seed": list(range(n_runs))},
        "max_attempts": 10})
    assert status == 201, sweep
    workers = [Service(data, service_env(data, port, **timing), args=("worker",), log_name=f"worker{i}.log") for i in range(n_workers)]
    for w in workers:
        w.start()
    rng = random.Random(0)
    kills, orphans, start = 0, 0, time.monotonic()
    runs = []
    while time.monotonic() - start < limit_s:
        time.sleep(kill_every if kills < max_kills else 1.0)
        runs = [call(base, "GET", f"/api/runs/{r}")[1] for r in sweep["run_ids"]]
        if all(r["status"] in TERMINAL for r in runs):
            break
        if kills < max_kills:
            victim = rng.randrange(n_workers)
            job_pids = descendants(workers[victim].proc.pid)
            workers[victim].stop(signal.SIGKILL)
            kills += 1
            time.sleep(0.5)
            orphans += sum(1 for p in job_pids if alive(p))  # a job process that outlived its worker
            workers[victim].start()
    elapsed = time.monotonic() - start
    for w in workers:
        w.stop()
    from sqlalchemy import func, select

    from storage.db import Database
    from storage.models import MetricPoint

    db = Database(f"sqlite:///{data / 'dualarm.db'}", migrate=False)
    with db.read() as s:
        repeated = s.execute(select(MetricPoint.job_id, MetricPoint.name, MetricPoint.env_steps, func.count())
                             .group_by(MetricPoint.job_id, MetricPoint.name, MetricPoint.env_steps)
                             .having(func.count() > 1)).all()
    db.dispose()
    svc.stop()
    attempts = collections.Counter(r["attempts"] for r in runs)
    return {
        "runs": n_runs, "workers": n_workers, "worker_kills": kills, "kill_every_s": kill_every,
        "job_processes_outliving_their_worker": orphans,
        "seconds": round(elapsed, 1), "statuses": dict(collections.Counter(r["status"] for r in runs)),
        "attempts_histogram": {str(k): v for k, v in sorted(attempts.items())},
        "resumed_from_checkpoint": sum(1 for r in runs if (r.get("result") or {}).get("resumed_from_env_steps")),
        "all_at_total_steps": all(r["timesteps_done"] == 600 for r in runs),
        "repeated_metric_steps": len(repeated),
    }


def phase_serve(tmp: Path, quick: bool) -> dict:
    repeats = 1 if quick else 3
    data = tmp / "serve"
    data.mkdir()
    port, viser = free_port(), free_port()
    base = f"http://127.0.0.1:{port}"
    env = service_env(data, port, workers=2, viser_port=viser, poll_s=0.3)
    svc = Service(data, env)
    rows = []
    run_id = None
    for i in range(repeats):
        svc.start()
        wait_healthy(base)
        if run_id is None:
            run_id = call(base, "POST", "/api/runs", {**SMOKE, "seed": 0, "total_timesteps": 1_000_000})[1]["id"]
        before = call(base, "GET", f"/api/runs/{run_id}")[1]["timesteps_done"]
        end = time.monotonic() + 90
        while time.monotonic() < end and call(base, "GET", f"/api/runs/{run_id}")[1]["timesteps_done"] <= before:
            time.sleep(0.3)
        kids = descendants(svc.proc.pid)
        killed_at = time.monotonic()
        svc.proc.kill()
        svc.proc.wait()
        while time.monotonic() - killed_at < 30 and any(alive(k) for k in kids):
            time.sleep(0.05)
        gone_s = time.monotonic() - killed_at
        left = [k for k in kids if alive(k)]
        job = stored_jobs(f"sqlite:///{data / 'dualarm.db'}")[0]
        rows.append({"processes_started": len(kids), "all_gone_s": round(gone_s, 2), "left_alive": len(left),
                     "job_status_after": job.status, "job_timesteps_done": job.timesteps_done})
    svc.start()
    wait_healthy(base)
    call(base, "POST", f"/api/runs/{run_id}/cancel")
    svc.stop()
    return {"repeats": rows, "all_gone_s_max": max(r["all_gone_s"] for r in rows),
            "any_left_alive": any(r["left_alive"] for r in rows)}


def _own_postgres(tmp: Path):
    """A PostgreSQL cluster of the campaign's own on a free loopback port: (url, restart(mode), stop), or the
    reason there can be none here."""
    initdb, pg_ctl = shutil.which("initdb"), shutil.which("pg_ctl")
    if not (initdb and pg_ctl):
        return "initdb and pg_ctl are not on PATH"
    as_user: list[str] = []
    if os.geteuid() == 0:  # PostgreSQL refuses to run as root
        try:
            import pwd

            pw = pwd.getpwnam("postgres")
        except KeyError:
            return "running as root and there is no 'postgres' user to run the cluster as"
        as_user = ["runuser", "-u", "postgres", "--"]
    pgdata = tmp / "pgdata"
    pgdata.mkdir(mode=0o700)
    if as_user:
        os.chown(pgdata, pw.pw_uid, pw.pw_gid)
        for folder in (tmp.parent, tmp):  # the postgres user must reach its data directory
            os.chmod(folder, 0o755)
    port = free_port()
    made = subprocess.run([*as_user, initdb, "-D", str(pgdata), "-A", "trust", "-U", "postgres"],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if made.returncode != 0:
        return f"initdb failed: {made.stdout.strip().splitlines()[-1] if made.stdout.strip() else made.returncode}"
    opts = f"-p {port} -k {pgdata} -c listen_addresses=127.0.0.1"
    log = pgdata / "server.log"

    def ctl(*args):
        subprocess.run([*as_user, pg_ctl, "-D", str(pgdata), "-o", opts, "-l", str(log), "-w", *args], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)

    ctl("start")
    return f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres", (lambda mode: ctl("restart", "-m", mode)), (lambda: ctl("stop", "-m", "fast"))


def phase_postgres(tmp: Path, quick: bool) -> dict:
    own = _own_postgres(tmp)
    if isinstance(own, str):
        return {"skipped": own}
    url, restart, stop_pg = own
    restarts = ["fast", "immediate"] if quick else ["fast", "immediate", "fast", "immediate"]
    data = tmp / "postgres"
    data.mkdir()
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    svc = Service(data, service_env(data, port, database_url=url, workers=2, heartbeat_s=1, lease_s=30, poll_s=0.3))
    try:
        svc.start()
        wait_healthy(base)
        worker_pids = sorted(children_of(svc.proc.pid))
        status, sweep = call(base, "POST", "/api/sweeps", {
            "name": "training through restarts", "base": {**SMOKE, "total_timesteps": 3000}, "grid": {"seed": [0, 1]}})
        assert status == 201, sweep
        end = time.monotonic() + 60  # until both runs train
        while time.monotonic() < end and not all(call(base, "GET", f"/api/runs/{r}")[1]["timesteps_done"] > 0 for r in sweep["run_ids"]):
            time.sleep(0.3)
        subs = Submitters(base, 2, True, priority=-10, pause_s=0.2)  # queued behind the sweep: never trained here
        subs.start()
        outages = []
        for mode in restarts:
            time.sleep(4)
            t0 = time.monotonic()
            restart(mode)
            outages.append({"mode": mode, "restart_s": round(time.monotonic() - t0, 2), "healthy_after_s": round(wait_healthy(base), 2)})
        time.sleep(2)
        subs.finish()
        end = time.monotonic() + 300
        while time.monotonic() < end:
            runs = [call(base, "GET", f"/api/runs/{r}")[1] for r in sweep["run_ids"]]
            if all(r["status"] in TERMINAL for r in runs):
                break
            time.sleep(1)
        still = sorted(p for p in children_of(svc.proc.pid) if p in worker_pids)
        result = {
            "restarts": outages,
            "training_runs": [{"status": r["status"], "attempts": r["attempts"], "timesteps_done": r["timesteps_done"],
                               "error": (r["error"] or "").splitlines()[0] if r["error"] else None} for r in runs],
            "workers_same_processes": still == worker_pids and len(worker_pids) >= 2,
            "database_writes_retried": (data / "serve.log").read_text().count("trying again"),
            "submissions": subs.verify(url),
        }
        return result
    finally:
        svc.stop()
        stop_pg()


class Tmpfs:
    def __init__(self, path: Path, size: str) -> None:
        self.path = path
        path.mkdir(parents=True, exist_ok=True)
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], check=True, capture_output=True)

    def remount(self, mode: str) -> None:
        subprocess.run(["mount", "-o", f"remount,{mode}", str(self.path)], check=True, capture_output=True)

    def fill(self, leave_bytes: int = 0) -> Path:
        """Write a filler file until the disk is full (or only ``leave_bytes`` are left)."""
        filler = self.path / "filler"
        with open(filler, "wb") as f:
            chunk = b"\0" * 65536
            try:
                while shutil.disk_usage(self.path).free - len(chunk) > leave_bytes:
                    f.write(chunk)
                    f.flush()
                while shutil.disk_usage(self.path).free > leave_bytes + 4096:
                    f.write(b"\0" * 4096)
                    f.flush()
            except OSError:
                pass
        return filler

    def unmount(self) -> None:
        subprocess.run(["umount", "-l", str(self.path)], capture_output=True)


def _posts(base: str, n: int, start_seed: int) -> collections.Counter:
    out = collections.Counter()
    details = set()
    for i in range(n):
        status, body = call(base, "POST", "/api/runs", {**SMOKE, "seed": start_seed + i, "max_attempts": 1})
        out[str(status)] += 1
        if status == 503:
            details.add(body["detail"][:160])
    return out, sorted(details)


def phase_disk(tmp: Path, quick: bool) -> dict:
    if os.geteuid() != 0 or not shutil.which("mount"):
        return {"skipped": "needs root to mount a small tmpfs"}
    out: dict = {}
    # (a, b) the database and artifacts on a small disk: full, then read-only
    mnt = tmp / "smalldisk"
    try:
        disk = Tmpfs(mnt, "32m")
    except subprocess.CalledProcessError as exc:
        return {"skipped": f"mount -t tmpfs failed: {exc.stderr.decode().strip()}"}
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    svc = Service(tmp, service_env(mnt, port), log_name="disk-serve.log")
    try:
        svc.start()
        wait_healthy(base)
        ok, _ = _posts(base, 3, 5_000)
        filler = disk.fill()
        full, full_detail = _posts(base, 10, 6_000)
        reads_full = call(base, "GET", "/api/runs?limit=5")[0]
        filler.unlink()
        after_full, _ = _posts(base, 2, 7_000)
        # read-only: a disk cannot be remounted read-only under files open for writing, so the service is
        # stopped, the disk made read-only, and the service started on it
        svc.stop()
        disk.remount("ro")
        svc.start()
        try:
            rc_ro = svc.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            rc_ro = None
        log_tail = (tmp / "disk-serve.log").read_text().strip().splitlines()
        ro_error = next((line for line in reversed(log_tail) if line.startswith("error:")), log_tail[-1] if log_tail else "")
        svc.stop()
        disk.remount("rw")
        svc.start()
        wait_healthy(base)
        after_ro, _ = _posts(base, 2, 9_000)
        svc.stop()
        import sqlite3

        con = sqlite3.connect(mnt / "dualarm.db")
        integrity = con.execute("PRAGMA integrity_check").fetchone()[0]
        seeds = sorted(r[0] for r in con.execute("SELECT json_extract(config, '$.seed') FROM jobs WHERE kind = 'train'"))
        con.close()
        acknowledged = ok["201"] + after_full["201"] + after_ro["201"]
        out["database_disk"] = {
            "before": dict(ok), "full": dict(full), "full_503_detail": full_detail, "reads_while_full": reads_full,
            "after_freeing": dict(after_full), "serve_on_read_only_exit_code": rc_ro, "serve_on_read_only_error": ro_error[:400],
            "after_rw": dict(after_ro),
            "runs_stored": len(seeds), "runs_acknowledged": acknowledged, "integrity_check": integrity,
        }
    finally:
        svc.stop()
        disk.unmount()
    # (c) a run whose artifact disk fills up: the job fails with the reason, no partial file is left
    art = tmp / "artifactdisk"
    disk = Tmpfs(art, "2m")
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    data = tmp / "artifacts-data"
    data.mkdir()
    svc = Service(data, service_env(data, port, artifacts_dir=art, workers=1, poll_s=0.3))
    try:
        svc.start()
        wait_healthy(base)
        disk.fill(leave_bytes=96 * 1024)  # room for the config, not for a checkpoint
        run = call(base, "POST", "/api/runs", {**SMOKE, "seed": 0, "max_attempts": 1})[1]
        end = time.monotonic() + 180
        while time.monotonic() < end:
            run = call(base, "GET", f"/api/runs/{run['id']}")[1]
            if run["status"] in TERMINAL:
                break
            time.sleep(0.5)
        partial = sorted(str(p.relative_to(art)) for p in art.rglob("*")
                         if p.is_file() and p.name != "filler" and (".tmp" in p.name or p.name.endswith(".part") or "latest.tmp" in p.parts))
        out["artifact_disk"] = {"status": run["status"], "error": (run["error"] or "").splitlines()[0] if run["error"] else None,
                                "partial_files_left": partial,
                                "health_after": call(base, "GET", "/api/health")[0]}
    finally:
        svc.stop()
        disk.unmount()
    return out


PHASES = {"api": phase_api, "workers": phase_workers, "serve": phase_serve, "postgres": phase_postgres, "disk": phase_disk}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", default=",".join(PHASES), help=f"comma-separated phases (default all: {','.join(PHASES)})")
    parser.add_argument("--quick", action="store_true", help="smaller counts and shorter phases (tests)")
    parser.add_argument("--out", type=Path, help="write the figures as JSON here")
    args = parser.parse_args()
    names = [n.strip() for n in args.only.split(",") if n.strip()]
    unknown = [n for n in names if n not in PHASES]
    if unknown:
        parser.error(f"--only: unknown phase(s) {unknown}; choose from {list(PHASES)}")
    results = {"machine": os.uname().nodename, "cpus": os.cpu_count(), "quick": args.quick, "phases": {}}
    with tempfile.TemporaryDirectory(prefix="dualarm-faults-") as tmp:
        for name in names:
            print(f"== {name}", flush=True)
            t0 = time.monotonic()
            sub = Path(tmp) / name
            sub.mkdir()
            results["phases"][name] = PHASES[name](sub, args.quick)
            results["phases"][name]["phase_s"] = round(time.monotonic() - t0, 1)
            print(json.dumps(results["phases"][name], indent=1), flush=True)
    if args.out:
        args.out.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
