"""Schemathesis over the app's OpenAPI schema: generated requests (valid and invalid) never get a 5xx."""

import tempfile

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error

from app.main import create_app
from app.settings import Settings

_DATA = tempfile.TemporaryDirectory(prefix="dualarm-fuzz-")
APP = create_app(Settings(data_dir=_DATA.name, max_sweep_runs=20))
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


@pytest.fixture(scope="module", autouse=True)
def lifespan():
    with TestClient(APP) as c:
        # Something to find: a run and a sweep, so that ids 1 and 2 exist.
        assert c.post("/api/runs", json={"action_space": "joint_position", "clearance_mm": 2, "seed": 0, "preset": "smoke"}).status_code == 201
        assert c.post("/api/sweeps", json={"base": {"preset": "smoke", "clearance_mm": 2, "action_space": "joint_position"}, "grid": {"seed": [1]}}).status_code == 201
        yield
    _DATA.cleanup()


@schema.parametrize()
@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_errors(case):
    case.call_and_validate(checks=[not_a_server_error])
