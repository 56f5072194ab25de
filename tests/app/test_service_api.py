"""The service through the REST API: workers, health, the token, the API process's imports, the static UI, a database that goes away.
(FastAPI's TestClient, lifespan on, a real SQLite database and artifact store; fixtures in tests/app/conftest.py.)"""

import subprocess
import sys

from fastapi.testclient import TestClient

from app.main import create_app

from tests.app.conftest import SMOKE, make_settings


def test_workers_and_health(client):
    workers = client.get("/api/workers").json()
    assert len(workers) == 1 and workers[0]["status"] == "stopped" and workers[0]["alive"] is False
    health = client.get("/api/health").json()
    assert health == {"status": "ok", "database": "ok", "backend": "sqlite", "workers_alive": 0}


def test_token_guards_writes_and_optionally_reads(tmp_path):
    with TestClient(create_app(make_settings(tmp_path, api_token="s3cret"))) as c:
        assert c.post("/api/runs", json=SMOKE).status_code == 401
        assert c.post("/api/runs", json=SMOKE, headers={"Authorization": "Bearer nope"}).status_code == 401
        r = c.post("/api/runs", json=SMOKE, headers={"Authorization": "Bearer s3cret"})
        assert r.status_code == 201
        assert c.get("/api/runs").status_code == 200  # reads stay open
        assert c.delete(f"/api/runs/{r.json()['id']}").status_code == 401
    with TestClient(create_app(make_settings(tmp_path, api_token="s3cret", read_requires_token=True))) as c:
        assert c.get("/api/runs").status_code == 401
        assert c.get("/api/runs", headers={"Authorization": "Bearer s3cret"}).json()["total"] == 1


def test_the_api_process_never_imports_torch(tmp_path):
    code = (
        "import sys; from fastapi.testclient import TestClient; from app.main import create_app; from app.settings import Settings;"
        f"c = TestClient(create_app(Settings(data_dir={str(tmp_path)!r}))); c.__enter__();"
        "assert c.post('/api/runs', json={'action_space': 'joint_position', 'clearance_mm': 2, 'seed': 0}).status_code == 201;"
        "print('torch' in sys.modules, 'stable_baselines3' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-W", "ignore", "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-2:] == ["False", "False"]


def test_static_index_is_served(fresh):
    r = fresh.get("/")
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]


def test_a_database_that_goes_away_gives_503_and_the_api_recovers(tmp_path):
    """PostgreSQL stops taking connections under a running API: health says so (503), other requests get a
    503 that says why, and everything answers again once the database is back."""
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    from tests.conftest import POSTGRES_ADMIN_URL, _postgres_database

    databases = _postgres_database()
    url = next(databases)
    name = make_url(url).database
    admin = create_engine(POSTGRES_ADMIN_URL, isolation_level="AUTOCOMMIT")
    try:
        with TestClient(create_app(make_settings(tmp_path, database_url=url))) as c:
            run = c.post("/api/runs", json=SMOKE).json()["id"]
            assert c.get("/api/health").status_code == 200 and c.get("/api/runs").json()["total"] == 1
            with admin.connect() as a:
                a.execute(text(f'ALTER DATABASE "{name}" ALLOW_CONNECTIONS false'))
                a.execute(text(f"SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = '{name}'"))
            health = c.get("/api/health")
            assert health.status_code == 503 and health.json()["database"].startswith("unreachable")
            for path in ("/api/runs", f"/api/runs/{run}", f"/api/runs/{run}/metrics?name=success_rate"):
                r = c.get(path)
                assert r.status_code == 503 and "database is unavailable" in r.json()["detail"], (path, r.text)
            with admin.connect() as a:
                a.execute(text(f'ALTER DATABASE "{name}" ALLOW_CONNECTIONS true'))
            assert c.get("/api/health").status_code == 200
            assert c.get("/api/runs").json()["items"][0]["id"] == run
    finally:
        admin.dispose()
        next(databases, None)  # drops the database
