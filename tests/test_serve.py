"""`dualarm serve` starts its workers and replay server and stops all of them, on SIGINT (Ctrl-C) and on
SIGTERM (a process manager, docker stop)."""

import os
import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import free_port, wait_healthy
from tests.test_worker import alive, children_of


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_serve_stops_everything_it_started(tmp_path, signum):
    port, viser_port = free_port(), free_port()
    env = {**os.environ, "DUALARM_DATA_DIR": str(tmp_path), "DUALARM_PORT": str(port), "DUALARM_WORKERS": "1",
           "DUALARM_VISER_PORT": str(viser_port)}
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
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
