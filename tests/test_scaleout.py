"""The multi-machine topology without Docker: the API and three `dualarm worker` processes on one PostgreSQL
database and one shared artifact directory; and the compose file's shape."""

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
import yaml

from tests.conftest import _postgres_database

ROOT = Path(__file__).resolve().parent.parent
SMOKE = {"action_space": "cartesian_impedance", "clearance_mm": 2, "preset": "smoke"}


@pytest.fixture
def postgres_url():
    yield from _postgres_database()


def _call(base, method, path, body=None):
    req = urllib.request.Request(base + path, method=method, data=json.dumps(body).encode() if body is not None else None,
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as resp:
        return json.loads(resp.read() or b"null")


@pytest.mark.slow
def test_api_and_three_workers_on_postgresql(postgres_url, tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    shared = tmp_path / "shared-artifacts"  # on several machines: one directory mounted on all of them
    env = {**os.environ, "DUALARM_DATABASE_URL": postgres_url, "DUALARM_ARTIFACTS_DIR": str(shared), "DUALARM_PORT": str(port),
           "DUALARM_WORKERS": "0", "DUALARM_VISER_PORT": "0", "DUALARM_HEARTBEAT_S": "0.5", "DUALARM_POLL_S": "0.2"}
    procs, logs = [], []
    try:
        for i, cmd in enumerate([["serve"], ["worker"], ["worker"], ["worker"]]):
            # each process its own data dir, as on separate machines: only the database and the artifacts are shared
            log = open(tmp_path / f"p{i}.log", "w")
            logs.append(log)
            procs.append(subprocess.Popen([sys.executable, "-m", "dualarm.cli", *cmd], stdout=log, stderr=subprocess.STDOUT,
                                          env={**env, "DUALARM_DATA_DIR": str(tmp_path / f"machine{i}")}))
        base = f"http://127.0.0.1:{port}"
        for _ in range(120):
            try:
                if _call(base, "GET", "/api/health")["backend"] == "postgresql":
                    break
            except OSError:
                time.sleep(0.25)
        runs = [_call(base, "POST", "/api/runs", {**SMOKE, "seed": s})["id"] for s in range(6)]
        end = time.monotonic() + 300
        while time.monotonic() < end:
            states = [_call(base, "GET", f"/api/runs/{r}")["status"] for r in runs]
            if all(s in ("succeeded", "failed", "cancelled") for s in states):
                break
            time.sleep(0.5)
        done = [_call(base, "GET", f"/api/runs/{r}") for r in runs]
        assert [d["status"] for d in done] == ["succeeded"] * 6, [d["error"] for d in done]
        assert all(d["attempts"] == 1 for d in done)  # each claimed once
        workers = _call(base, "GET", "/api/workers")
        assert len(workers) == 3 and sum(w["alive"] for w in workers) == 3
        # the models landed in the shared directory and the API serves them
        assert all((shared / f"runs/{r}/model.zip").exists() for r in runs)
        with urllib.request.urlopen(f"{base}/api/runs/{runs[0]}/model", timeout=30) as resp:
            assert resp.read()[:2] == b"PK"
        # more than one machine did the work (the finished rows keep no worker id: read it from the results' logs)
        busy = sum(1 for i in (1, 2, 3) if "succeeded" in (tmp_path / f"p{i}.log").read_text())
        assert busy >= 2
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                p.kill()
        for log in logs:
            log.close()


def test_compose_file_has_the_scale_out_topology():
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    services = compose["services"]
    assert set(services) == {"postgres", "api", "worker"}
    assert "pg_isready" in " ".join(services["postgres"]["healthcheck"]["test"])
    for name in ("api", "worker"):
        svc = services[name]
        assert svc["depends_on"]["postgres"]["condition"] == "service_healthy"
        assert svc["environment"]["DUALARM_DATABASE_URL"].startswith("postgresql+psycopg://")
        assert "artifacts:/artifacts" in svc["volumes"] and svc["environment"]["DUALARM_ARTIFACTS_DIR"] == "/artifacts"
    assert services["api"]["command"] == ["dualarm", "serve"] and services["api"]["environment"]["DUALARM_WORKERS"] == "0"
    assert services["worker"]["command"] == ["dualarm", "worker"] and "ports" not in services["worker"]  # scalable
    assert set(compose["volumes"]) == {"postgres-data", "artifacts"}
    docker = shutil.which("docker")
    if docker and subprocess.run([docker, "compose", "version"], capture_output=True).returncode == 0:
        out = subprocess.run([docker, "compose", "-f", str(ROOT / "docker-compose.yml"), "config", "--quiet"], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
