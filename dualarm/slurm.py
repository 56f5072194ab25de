"""Workers as Slurm jobs: ``dualarm workers slurm`` writes one batch script (a job array of N workers) and submits
it with ``sbatch``.

Each array task runs one ``dualarm worker`` as a job step (``srun``), against the service's database and
artifact store, which every node must reach: a PostgreSQL database (a SQLite file is refused) and a shared
directory. Slurm's signals are the queue's: a worker gets SIGTERM on ``scancel --signal=TERM``, on preemption,
and ``signal_lead_s`` seconds before its time limit (``--signal=TERM@...``); that is a warm stop (the running
job checkpoints and goes back to the queue, where another worker resumes it). A worker exits on its own once
the queue has had nothing for it for ``idle_exit_s`` seconds, so an array does not hold nodes for an empty
queue.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

from sqlalchemy.engine import make_url

# Slurm's forms: minutes, MM:SS, HH:MM:SS, D-HH, D-HH:MM, D-HH:MM:SS, UNLIMITED
_TIME = re.compile(r"^(\d+(:\d{1,2}){0,2}|\d+-\d{1,2}(:\d{1,2}){0,2}|UNLIMITED|INFINITE)$")
_LOCAL_HOSTS = ("localhost", "::1", "")
_NAME = re.compile(r"^[A-Za-z0-9_.,-]+$")
_MEM = re.compile(r"^\d+[KMGT]?$")


class SlurmError(ValueError):
    """A request Slurm workers cannot be started from, or an sbatch that failed; the message says why."""


@dataclasses.dataclass(frozen=True)
class SlurmWorkers:
    count: int
    database_url: str
    artifacts_dir: Path
    log_dir: Path
    time: str = "04:00:00"
    partition: str | None = None
    account: str | None = None
    cpus_per_task: int = 1
    gpus: int = 0
    mem: str | None = None
    idle_exit_s: float = 300.0
    signal_lead_s: int = 120
    python: str = sys.executable
    job_name: str = "dualarm-worker"
    local_database: bool = False  # the cluster is this machine alone (scripts/slurm_local.sh): a local address is fine

    def __post_init__(self) -> None:
        if self.count < 1:
            raise SlurmError(f"--count must be >= 1 (got {self.count})")
        if self.cpus_per_task < 1:
            raise SlurmError(f"--cpus-per-task must be >= 1 (got {self.cpus_per_task})")
        if self.gpus < 0:
            raise SlurmError(f"--gpus must be >= 0 (got {self.gpus})")
        if not _TIME.match(self.time):
            raise SlurmError(f"--time must be a Slurm time limit such as 04:00:00, 90 or 1-00:00:00 (got {self.time!r})")
        for flag, value in (("--partition", self.partition), ("--account", self.account)):
            if value is not None and not _NAME.match(value):
                raise SlurmError(f"{flag} must be a Slurm name (letters, digits, _ . , -; got {value!r})")
        if self.mem is not None and not _MEM.match(self.mem):
            raise SlurmError(f"--mem must be a size such as 8G or 16000M (got {self.mem!r})")
        if self.idle_exit_s <= 0:
            raise SlurmError(f"--idle-exit-s must be > 0 (got {self.idle_exit_s:g})")
        if self.signal_lead_s < 1:
            raise SlurmError(f"--signal-lead-s must be >= 1 (got {self.signal_lead_s})")
        if any(c.isspace() for c in str(self.log_dir)):
            raise SlurmError(f"--log-dir must be a path without spaces (Slurm's #SBATCH --output takes no quoting; got {str(self.log_dir)!r})")
        try:
            url = make_url(self.database_url)
        except Exception as exc:  # noqa: BLE001 - SQLAlchemy's ArgumentError for a malformed URL
            raise SlurmError(f"DUALARM_DATABASE_URL is not a database URL (got {self.database_url!r}: {exc})") from None
        backend = url.get_backend_name()
        host = url.host or ""
        if backend != "sqlite" and not self.local_database and (host in _LOCAL_HOSTS or host.startswith("127.")):
            raise SlurmError(
                f"Slurm workers run on other nodes, and DUALARM_DATABASE_URL names this machine's own address "
                f"({url.host or 'a local socket'}): give the database server's hostname, e.g. "
                "postgresql+psycopg://user@dbhost:5432/dualarm (or --local-database on a one-node cluster on this machine)")
        if backend == "sqlite":
            raise SlurmError(
                f"Slurm workers need a database every node can reach, and DUALARM_DATABASE_URL is a SQLite file "
                f"({self.database_url}): set DUALARM_DATABASE_URL to the service's PostgreSQL database, e.g. "
                "postgresql+psycopg://user@dbhost:5432/dualarm (README, \"Several machines\")")

    @property
    def device(self) -> str:
        return "cuda" if self.gpus else "cpu"


def batch_script(w: SlurmWorkers) -> str:
    """The sbatch script for ``w``: a job array of ``w.count`` tasks, one worker each. It holds no database URL
    (``submit`` passes it in the job's environment)."""
    lines = [
        "#!/bin/bash",
        f"#SBATCH --job-name={w.job_name}",
        f"#SBATCH --array=0-{w.count - 1}",
        "#SBATCH --ntasks=1",
        f"#SBATCH --cpus-per-task={w.cpus_per_task}",
        f"#SBATCH --time={w.time}",
        # SIGTERM to the worker (the job step) this long before the time limit: a warm stop, with the rest of
        # the time (and Slurm's KillWait after the limit) to checkpoint
        f"#SBATCH --signal=TERM@{w.signal_lead_s}",
        f"#SBATCH --output={w.log_dir}/%x-%A_%a.out",
        "#SBATCH --open-mode=append",
    ]
    if w.partition:
        lines.append(f"#SBATCH --partition={w.partition}")
    if w.account:
        lines.append(f"#SBATCH --account={w.account}")
    if w.gpus:
        lines.append(f"#SBATCH --gpus={w.gpus}")
    if w.mem:
        lines.append(f"#SBATCH --mem={w.mem}")
    lines += [
        "",
        "# The service's database and artifact store: every node must reach both (PostgreSQL, a shared directory).",
        "# DUALARM_DATABASE_URL comes with the job's environment (sbatch --export=ALL), not in this script: Slurm",
        "# keeps a job's script (scontrol write batch_script, accounting), and the URL may hold a password.",
        ': "${DUALARM_DATABASE_URL:?not set: submit with dualarm workers slurm}"',
        f"export DUALARM_ARTIFACTS_DIR={shlex.quote(str(w.artifacts_dir))}",
        f"export DUALARM_DEVICE={w.device}",
        f"export DUALARM_TORCH_THREADS={w.cpus_per_task}",
        "# a worker here is supervised by Slurm, not by the `dualarm serve` the submission may have come from",
        "unset DUALARM_SUPERVISOR_PID",
        "",
        "# one job step, so that scancel --signal and the time-limit signal reach the worker itself",
        f"exec srun --ntasks=1 --cpus-per-task={w.cpus_per_task} {shlex.quote(w.python)} -m dualarm worker "
        f"--idle-exit-s {w.idle_exit_s:g}",
        "",
    ]
    return "\n".join(lines)


def submit(w: SlurmWorkers, sbatch: str = "sbatch") -> tuple[str, list[str]]:
    """Submit ``w``'s batch script; returns the array's job id and its tasks' ids (``<id>_<i>``)."""
    if shutil.which(sbatch) is None:
        raise SlurmError(f"{sbatch} is not on PATH: run this on a machine that can submit Slurm jobs (a login node)")
    try:
        w.log_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SlurmError(f"--log-dir {w.log_dir} cannot be made: {exc}") from None
    env = {k: v for k, v in os.environ.items() if k != "DUALARM_SUPERVISOR_PID"}
    env["DUALARM_DATABASE_URL"] = w.database_url  # the resolved URL, to every task through --export=ALL
    proc = subprocess.run([sbatch, "--parsable", "--export=ALL"], input=batch_script(w), text=True, capture_output=True, env=env)
    if proc.returncode != 0:
        raise SlurmError(f"sbatch refused the workers (exit code {proc.returncode}): {proc.stderr.strip() or proc.stdout.strip()}")
    job_id = proc.stdout.strip().split(";")[0]  # "<id>" or "<id>;<cluster>"
    if not job_id.isdigit():
        raise SlurmError(f"sbatch answered {proc.stdout.strip()!r}, not a job id")
    return job_id, [f"{job_id}_{i}" for i in range(w.count)]

