"""`dualarm serve` starts its workers and replay server and stops all of them, on SIGINT (Ctrl-C) and on
SIGTERM (a process manager, docker stop)."""

import os
import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import alive, children_of, descendants, free_port, wait_healthy


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_serve_stops_everything_it_started(tmp_path, signum):
    port, viser_port = free_port(), free_port()
    env = {**os.environ, "DUALARM_DATA_DIR": str(tmp_path), "DUALARM_PORT": str(port), "DUALARM_WORKERS": "1",
           "DUALARM_VISER_PORT": str(viser_port)}
    proc = subprocess.Popen([sys.executable, "-m", "dualarm.cli", "serve"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_healthy(port)
        kids = children_of(proc.pid)
        assert len(kids) >= 2  # the embedded worker and the live replay server
        proc.send_signal(signum)
        assert proc.wait(timeout=60) == 0
        end = time.monotonic() + 30
        while time.monotonic() < end and any(alive(k) for k in kids):
            time.sleep(0.2)
        assert not any(alive(k) for k in kids), "serve left processes running"
    finally:
        if proc.poll() is None:
            proc.kill()


def _serve_env(tmp_path, port: int, viser_port: int) -> dict:
    return {**os.environ, "DUALARM_DATA_DIR": str(tmp_path), "DUALARM_PORT": str(port), "DUALARM_WORKERS": "1",
            "DUALARM_VISER_PORT": str(viser_port), "DUALARM_POLL_S": "0.5"}


@pytest.mark.slow
def test_sigkill_of_serve_ends_its_worker_job_and_replay_server_and_gives_the_job_back(tmp_path):
    """What an OOM killer or a crashed terminal does: `kill -9` of serve while its worker trains. Within 5 s no
    process it started is left (worker, the worker's job process, replay server) and the job is queued again."""
    import json
    import urllib.request

    from storage.db import Database
    from storage.models import Job

    port, viser_port = free_port(), free_port()
    proc = subprocess.Popen([sys.executable, "-m", "dualarm.cli", "serve"], env=_serve_env(tmp_path, port, viser_port),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_healthy(port)
        body = json.dumps({"action_space": "cartesian_impedance", "clearance_mm": 2, "seed": 0, "preset": "smoke",
                           "total_timesteps": 100000}).encode()
        req = urllib.request.Request(f"http://127.0.0.1:{port}/api/runs", data=body, method="POST",
                                     headers={"Content-Type": "application/json"})
        run_id = json.loads(urllib.request.urlopen(req, timeout=30).read())["id"]
        end = time.monotonic() + 60
        while time.monotonic() < end:  # until the job has made progress: its process is training
            run = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/api/runs/{run_id}", timeout=10).read())
            if run["timesteps_done"] > 0:
                break
            time.sleep(0.3)
        assert run["timesteps_done"] > 0, f"run {run_id} made no progress in 60 s: {run['status']}"
        kids = descendants(proc.pid)
        assert len(kids) >= 3, kids  # worker, its job process, replay server
        proc.kill()
        proc.wait(timeout=10)
        end = time.monotonic() + 5
        while time.monotonic() < end and any(alive(k) for k in kids):
            time.sleep(0.1)
        assert not [k for k in kids if alive(k)], "processes of the killed serve are still running"
        db = Database(f"sqlite:///{tmp_path / 'dualarm.db'}", migrate=False)
        try:
            with db.read() as s:
                job = s.get(Job, run_id)
            assert job.status == "queued" and job.worker_id is None  # given back: the next worker resumes it
        finally:
            db.dispose()
    finally:
        for k in descendants(proc.pid) if proc.poll() is None else []:
            os.kill(k, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()


def test_a_taken_port_is_a_clear_error_not_a_silent_move(tmp_path):
    import socket

    for setting, env_port in (("DUALARM_VISER_PORT", {"DUALARM_VISER_PORT": None}), ("DUALARM_PORT", {"DUALARM_PORT": None})):
        with socket.socket() as taken:
            taken.bind(("127.0.0.1", 0))
            taken.listen()
            busy = taken.getsockname()[1]
            # the other port free and not the taken one (the kernel may hand out a just-released number again)
            port, viser = free_port(), free_port()
            while busy in (port, viser) or port == viser:
                port, viser = free_port(), free_port()
            env = _serve_env(tmp_path, port, viser)
            env.update({k: str(busy) for k in env_port})
            out = subprocess.run([sys.executable, "-m", "dualarm.cli", "serve"], env=env, capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, out.stderr
        assert f"port {busy} on 127.0.0.1 is taken" in out.stderr and setting in out.stderr


def test_a_replay_server_on_a_taken_port_refuses_instead_of_moving(tmp_path):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy = taken.getsockname()[1]
        env = {**os.environ, "DUALARM_DATA_DIR": str(tmp_path)}
        out = subprocess.run([sys.executable, "-m", "dualarm.cli", "replay", "--port", str(busy)], env=env,
                             capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and f"port {busy} on 127.0.0.1 is taken" in out.stderr and "DUALARM_VISER_PORT" in out.stderr
