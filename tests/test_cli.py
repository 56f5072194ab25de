import os
import subprocess
import sys
from pathlib import Path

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

    from app import client as client_mod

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
