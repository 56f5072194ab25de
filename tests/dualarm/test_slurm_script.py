"""`dualarm workers slurm`'s batch script and its checks, without a cluster (tests/test_slurm.py submits to a real one);
and the worker's side: its Slurm identity and its idle exit."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dualarm.slurm import SlurmError, SlurmWorkers, batch_script
from worker.loop import Worker, WorkerOptions, slurm_identity

PG = "postgresql+psycopg://alice:s3cret@dbhost:5432/dualarm"


def request(**kw) -> SlurmWorkers:
    base = dict(count=3, database_url=PG, artifacts_dir=Path("/shared/artifacts"), log_dir=Path("/shared/logs"))
    return SlurmWorkers(**{**base, **kw})


def directives(script: str) -> dict[str, str]:
    out = {}
    for line in script.splitlines():
        if line.startswith("#SBATCH --"):
            key, _, value = line[len("#SBATCH --"):].partition("=")
            out[key] = value
    return out


def test_the_script_is_an_array_of_worker_steps_with_the_services_settings():
    script = batch_script(request(time="12:00:00", cpus_per_task=4, partition="cpu", account="lab", mem="8G", idle_exit_s=60))
    d = directives(script)
    assert d["array"] == "0-2" and d["cpus-per-task"] == "4" and d["time"] == "12:00:00" and d["signal"] == "TERM@120"
    assert d["partition"] == "cpu" and d["account"] == "lab" and d["mem"] == "8G" and "gpus" not in d
    assert d["output"] == "/shared/logs/%x-%A_%a.out"
    assert "DUALARM_DATABASE_URL=" not in script and "s3cret" not in script  # the URL comes in the environment
    assert "export DUALARM_ARTIFACTS_DIR=/shared/artifacts" in script and "export DUALARM_DEVICE=cpu" in script
    assert "export DUALARM_TORCH_THREADS=4" in script and "unset DUALARM_SUPERVISOR_PID" in script
    assert script.rstrip().splitlines()[-1] == f"exec srun --ntasks=1 --cpus-per-task=4 {sys.executable} -m dualarm worker --idle-exit-s 60"


def test_gpus_set_the_device_to_cuda():
    script = batch_script(request(gpus=2))
    assert directives(script)["gpus"] == "2" and "export DUALARM_DEVICE=cuda" in script


@pytest.mark.parametrize("field, value, words", [
    ("count", 0, "--count must be >= 1 (got 0)"),
    ("cpus_per_task", 0, "--cpus-per-task must be >= 1 (got 0)"),
    ("gpus", -1, "--gpus must be >= 0 (got -1)"),
    ("time", "tomorrow", "--time must be a Slurm time limit"),
    ("time", "1:2:3:4", "--time must be a Slurm time limit"),
    ("partition", "cpu; rm -rf /", "--partition must be a Slurm name"),
    ("mem", "lots", "--mem must be a size such as 8G"),
    ("idle_exit_s", 0, "--idle-exit-s must be > 0 (got 0)"),
    ("signal_lead_s", 0, "--signal-lead-s must be >= 1 (got 0)"),
    ("log_dir", Path("/shared/my logs"), "--log-dir must be a path without spaces"),
    ("database_url", "postgresql+psycopg://u@localhost/d", "names this machine's own address (localhost)"),
    ("database_url", "postgresql+psycopg://u@127.0.0.1:5432/d", "names this machine's own address (127.0.0.1)"),
    ("database_url", "not a url", "is not a database URL"),
])
def test_each_bad_option_is_refused_by_name_and_value(field, value, words):
    with pytest.raises(SlurmError) as err:
        request(**{field: value})
    named = str(value) if field != "database_url" or "://" not in str(value) else str(value).split("@")[1].split(":")[0].split("/")[0]
    assert words in str(err.value) and named in str(err.value), str(err.value)


@pytest.mark.parametrize("limit", ["240", "90:00", "1-12", "2-00:30:00", "UNLIMITED"])
def test_slurms_time_forms_are_taken(limit):
    assert directives(batch_script(request(time=limit)))["time"] == limit


def test_a_local_database_is_taken_for_a_one_node_cluster_on_this_machine():
    assert request(database_url="postgresql+psycopg://u@127.0.0.1:5432/d", local_database=True).count == 3


def test_a_sqlite_database_is_refused_with_what_to_set():
    with pytest.raises(SlurmError) as err:
        request(database_url="sqlite:////home/me/data/dualarm.db")
    assert "SQLite" in str(err.value) and "set DUALARM_DATABASE_URL" in str(err.value) and "dualarm.db" in str(err.value)


def test_without_sbatch_the_command_says_where_to_run_it(tmp_path):
    env = {**os.environ, "PATH": str(Path(sys.executable).parent), "DUALARM_DATABASE_URL": PG, "DUALARM_DATA_DIR": str(tmp_path)}
    proc = subprocess.run([sys.executable, "-m", "dualarm.cli", "workers", "slurm", "--count", "1"], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "sbatch is not on PATH" in proc.stderr, proc.stderr


def test_slurm_identity_names_the_array_task_and_node():
    assert slurm_identity({}) == (None, None)
    assert slurm_identity({"SLURM_JOB_ID": "41", "SLURMD_NODENAME": "n3"}) == ("41", "n3")
    env = {"SLURM_JOB_ID": "44", "SLURM_ARRAY_JOB_ID": "40", "SLURM_ARRAY_TASK_ID": "4", "SLURMD_NODENAME": "n1"}
    assert slurm_identity(env) == ("40_4", "n1")


def test_a_worker_with_an_idle_exit_leaves_an_empty_queue_after_that_long(tmp_path):
    options = WorkerOptions(database_url=f"sqlite:///{tmp_path / 'q.db'}", artifacts_dir=tmp_path, poll_s=0.1,
                            heartbeat_s=0.5, lease_s=5, idle_exit_s=1.0)
    start = time.monotonic()
    assert Worker(options).run() == 0
    assert 1.0 <= time.monotonic() - start < 20
    with pytest.raises(ValueError, match="idle_exit_s must be > 0"):
        WorkerOptions(database_url="sqlite://", artifacts_dir=tmp_path, idle_exit_s=0)
