import os
import subprocess
import sys
from pathlib import Path

import pytest

DUALARM = str(Path(sys.executable).with_name("dualarm"))


def run(*args, data_dir):
    env = {**os.environ, "DUALARM_DATA_DIR": str(data_dir)}
    return subprocess.run([DUALARM, *args], capture_output=True, text=True, env=env, timeout=300)


def test_env_demo_inserts_and_writes_recordings(tmp_path):
    result = run("env-demo", "--action-space", "cartesian_impedance", "--clearance-mm", "0.5", "--episodes", "1", data_dir=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "1/1 insertions succeeded" in result.stdout
    assert "inserted after" in result.stdout
    files = list((tmp_path / "episodes").glob("*.npz"))
    assert len(files) == 1 and files[0].stat().st_size > 0


def test_env_demo_reports_bad_input_clearly(tmp_path):
    result = run("env-demo", "--clearance-mm", "0", data_dir=tmp_path)
    assert result.returncode == 2
    assert "clearance_mm must be a number > 0 and <= 10 (got 0.0)" in result.stderr
    result = run("env-demo", "--action-space", "torque", data_dir=tmp_path)
    assert result.returncode == 2
    assert "action_space must be one of" in result.stderr and "'torque'" in result.stderr


def test_client_creates_retry_on_connection_errors_with_one_idempotency_key(monkeypatch):
    """The CLI's client (one layer, against a stdlib HTTP server): the first try's connection is cut after the
    server read it (an answer lost on the way back), the second gets a 503, the third succeeds; all three
    carry the same Idempotency-Key, so a server that did create on the first try creates nothing more."""
    import http.server
    import json
    import threading

    from dualarm import client as client_mod

    monkeypatch.setattr(client_mod.time, "sleep", lambda s: None)
    seen = []

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_POST(self):
            self.rfile.read(int(self.headers["Content-Length"]))
            seen.append(self.headers.get("Idempotency-Key"))
            if len(seen) == 1:
                self.connection.shutdown(2)  # drop the answer
                return
            if len(seen) == 2:
                self.send_response(503)
                self.send_header("Content-Type", "application/json")
                self.end_headers()
                self.wfile.write(b'{"detail": "the database is unavailable"}')
                return
            self.send_response(201)
            self.send_header("Content-Type", "application/json")
            self.end_headers()
            self.wfile.write(json.dumps({"id": 1}).encode())

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        c = client_mod.Client(f"http://127.0.0.1:{server.server_address[1]}")
        assert c.create("/api/runs", {"seed": 0}) == {"id": 1}
        assert len(seen) == 3 and seen[0] and len(set(seen)) == 1
        seen.clear()
        c.create("/api/runs", {"seed": 0})
        assert len(seen) == 3 and len(set(seen)) == 1  # a new command: a new key, kept over its retries
    finally:
        server.shutdown()
        server.server_close()


@pytest.fixture(scope="module")
def live_server(tmp_path_factory):
    """`dualarm serve --workers 0` on a free port (a real uvicorn server; nothing trains)."""
    from tests.conftest import free_port, wait_healthy

    tmp = tmp_path_factory.mktemp("cli-server")
    port = free_port()
    env = {**os.environ, "DUALARM_DATA_DIR": str(tmp), "DUALARM_PORT": str(port), "DUALARM_WORKERS": "0", "DUALARM_VISER_PORT": "0"}
    env.pop("DUALARM_API_TOKEN", None)
    proc = subprocess.Popen([sys.executable, "-m", "dualarm.cli", "serve"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_healthy(port)
        yield f"http://127.0.0.1:{port}", tmp
    finally:
        proc.terminate()
        proc.wait(timeout=60)


def _cli(url, *args):
    return subprocess.run([DUALARM, *args, "--url", url], capture_output=True, text=True, timeout=120)


def test_the_client_commands_and_their_exit_codes(live_server):
    import json
    import re
    import sqlite3

    url, tmp = live_server
    out = _cli(url, "submit", "--action-space", "joint_position", "--clearance-mm", "2", "--seed", "4", "--preset", "smoke")
    assert out.returncode == 0, out.stderr
    run_id = int(re.match(r"run (\d+) queued: joint_position-2mm-smoke-seed4", out.stdout).group(1))
    out = _cli(url, "runs")
    assert out.returncode == 0 and "joint_position-2mm-smoke-seed4" in out.stdout and "1 of 1 runs" in out.stdout
    out = _cli(url, "show", str(run_id))
    assert out.returncode == 0 and json.loads(out.stdout)["config"]["seed"] == 4
    out = _cli(url, "eval", str(run_id), "--kind", "disturbance", "--settings", "0,20", "--episodes", "2", "--priority", "7")
    assert out.returncode == 0 and f"of run {run_id} queued (disturbance)" in out.stdout, out.stderr
    evaluation_id = int(re.match(r"evaluation (\d+) ", out.stdout).group(1))
    with sqlite3.connect(tmp / "dualarm.db") as db:  # the queue's order is not in the API: read the row
        assert db.execute("SELECT priority FROM jobs WHERE id = ?", (evaluation_id,)).fetchone() == (7,)
    sweep = tmp / "sweep.json"
    sweep.write_text(json.dumps({"base": {"preset": "smoke", "clearance_mm": 2, "action_space": "cartesian_impedance"},
                                 "grid": {"seed": [0, 1]}}))
    out = _cli(url, "sweep", str(sweep))
    assert out.returncode == 0 and re.match(r"sweep \d+: 2 runs queued", out.stdout), out.stderr
    out = _cli(url, "cancel", str(run_id))
    assert out.returncode == 0 and f"run {run_id}: cancelled" in out.stdout
    # a bundle taken in for its finished runs: its queued run comes in cancelled, and nothing is queued
    out = _cli(url, "submit", "--action-space", "joint_position", "--clearance-mm", "2", "--seed", "6", "--preset", "smoke")
    queued = int(re.match(r"run (\d+) queued", out.stdout).group(1))
    out = _cli(url, "export", "run", str(queued), "--out", str(tmp / "queued.tar.gz"))
    assert out.returncode == 0, out.stderr
    out = _cli(url, "import", str(tmp / "queued.tar.gz"), "--unfinished", "later")
    assert out.returncode == 2 and "--unfinished: invalid choice: 'later'" in out.stderr
    out = _cli(url, "import", str(tmp / "queued.tar.gz"), "--unfinished", "cancel")
    copy = int(re.search(rf"jobs \(bundle -> here\) {queued} -> (\d+);", out.stdout).group(1))
    assert out.returncode == 0 and out.stdout.strip().endswith(f"taken in cancelled: {copy}") and "queued again" not in out.stdout
    assert json.loads(_cli(url, "show", str(copy)).stdout)["status"] == "cancelled"
    # 2: the server refused the request, and says why
    out = _cli(url, "submit", "--action-space", "joint_position", "--clearance-mm", "99", "--seed", "0")
    assert out.returncode == 2 and "clearance_mm" in out.stderr
    out = _cli(url, "show", "999999")
    assert out.returncode == 2 and "no run with id 999999" in out.stderr
    out = _cli(url, "cancel", str(run_id))  # already cancelled: 409
    assert out.returncode == 2 and "already cancelled" in out.stderr
    out = _cli(url, "eval", str(run_id), "--kind", "peg_offset", "--settings", "a,b")
    assert out.returncode == 2 and "--settings must be numbers" in out.stderr
    out = _cli(url, "sweep", str(tmp / "missing.json"))
    assert out.returncode == 2 and "cannot read sweep file" in out.stderr
    # 3: nothing listens there
    from tests.conftest import free_port

    out = _cli(f"http://127.0.0.1:{free_port()}", "runs")
    assert out.returncode == 3 and out.stderr
