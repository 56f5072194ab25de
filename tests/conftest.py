import gymnasium as gym
import pytest

import envs


@pytest.fixture
def make_env():
    """Make envs by id with options; closes them after the test."""
    made = []

    def _make(**options):
        env = gym.make(envs.ENV_ID, **options)
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()


# --- databases: every queue test runs on SQLite and on a real PostgreSQL ------------------------------
import os  # noqa: E402
import uuid  # noqa: E402

POSTGRES_ADMIN_URL = os.environ.get("DUALARM_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
POSTGRES_HINT = (
    "no PostgreSQL reachable at DUALARM_TEST_POSTGRES_URL (default postgresql+psycopg://postgres@127.0.0.1:5432/test); "
    "point it at a server where this user may CREATE DATABASE to run the PostgreSQL tests"
)


def _postgres_database():
    """Create a fresh database on the server; yields its URL; drops it afterwards."""
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    admin = create_engine(POSTGRES_ADMIN_URL, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as c:
            c.execute(text("SELECT 1"))
    except Exception as exc:  # noqa: BLE001 - any failure to reach the server
        admin.dispose()
        if os.environ.get("DUALARM_REQUIRE_POSTGRES"):
            pytest.fail(f"DUALARM_REQUIRE_POSTGRES is set but {POSTGRES_HINT} ({type(exc).__name__}: {exc})")
        pytest.skip(POSTGRES_HINT)
    name = f"dualarm_test_{uuid.uuid4().hex[:12]}"
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    try:
        yield make_url(POSTGRES_ADMIN_URL).set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as c:
            c.execute(text(f"SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = '{name}' AND pid <> pg_backend_pid()"))
            c.execute(text(f'DROP DATABASE IF EXISTS "{name}"'))
        admin.dispose()


@pytest.fixture(params=["sqlite", "postgresql"])
def database_url(request, tmp_path):
    """A new, empty database per test: a SQLite file, or a database created (and dropped) on PostgreSQL."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'dualarm.db'}"
    else:
        yield from _postgres_database()


# --- live servers ------------------------------------------------------------------------------------
def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_healthy(port: int, timeout: float = 120.0) -> None:
    """Wait until a `dualarm serve` on ``port`` answers /api/health; fail the test after ``timeout`` seconds."""
    import time
    import urllib.request

    end = time.monotonic() + timeout
    last: OSError | None = None
    while time.monotonic() < end:
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health", timeout=1)
            return
        except OSError as exc:
            last = exc
            time.sleep(0.25)
    pytest.fail(f"the server on port {port} did not answer /api/health within {timeout:.0f} s (last: {last})")


# --- one trained model for the whole test run ----------------------------------------------------------
@pytest.fixture(scope="session")
def trained_run(tmp_path_factory):
    """A data dir holding one finished smoke run (a real worker trained it) and its recorded disturbance
    evaluation: ``(settings, run_id, evaluation_id)``. Trained once per test run; tests that change the data
    copy the directory first."""
    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.settings import Settings
    from worker.loop import Worker, WorkerOptions

    tmp = tmp_path_factory.mktemp("trained")
    settings = Settings(data_dir=tmp, heartbeat_s=0.5, lease_s=5, poll_s=0.2, retry_backoff_s=0)
    with TestClient(create_app(settings)) as c:
        run = c.post("/api/runs", json={"action_space": "cartesian_impedance", "clearance_mm": 2.0, "seed": 0, "preset": "smoke"}).json()
        ev = c.post(f"/api/runs/{run['id']}/evaluations", json={"kind": "disturbance", "settings": [0, 25], "episodes": 2, "record": 1}).json()
    Worker(WorkerOptions(database_url=settings.resolved_database_url, artifacts_dir=settings.resolved_artifacts_dir,
                         heartbeat_s=0.5, lease_s=5, poll_s=0.2, retry_backoff_s=0, exit_when_idle=True)).run()
    return settings, run["id"], ev["id"]


# --- processes ------------------------------------------------------------------------------------------
from dualarm.supervision import alive, children_of, descendants  # noqa: E402,F401 - the tests' process helpers
