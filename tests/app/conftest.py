"""The REST API tests' fixtures: the data of one real smoke run and one recorded evaluation come from a real
worker (tests/conftest.py's ``trained_run``); fresh APIs on an empty data dir, on SQLite and on PostgreSQL."""

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings

SMOKE = {"action_space": "cartesian_impedance", "clearance_mm": 2.0, "seed": 0, "preset": "smoke"}


def make_settings(tmp, **kw) -> Settings:
    return Settings(data_dir=tmp, heartbeat_s=0.5, lease_s=5, poll_s=0.2, retry_backoff_s=0, **kw)


@pytest.fixture(scope="module")
def finished(trained_run):
    """A data dir holding one finished smoke run and its recorded disturbance evaluation (conftest's, shared)."""
    return trained_run


@pytest.fixture
def client(finished):
    with TestClient(create_app(finished[0])) as c:
        yield c


@pytest.fixture
def fresh(tmp_path):
    with TestClient(create_app(make_settings(tmp_path))) as c:
        yield c


@pytest.fixture
def fresh_on(database_url, tmp_path):
    """A fresh API on SQLite and on PostgreSQL (where the cache check runs in the thread pool)."""
    with TestClient(create_app(make_settings(tmp_path, database_url=database_url))) as c:
        yield c


def db_url_of(client) -> str:
    return client.app.state.settings.resolved_database_url
