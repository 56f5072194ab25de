"""Schemathesis over the app's OpenAPI document with every check it has (``--checks all``): no server error,
no response that violates its documented schema, no undocumented status code, no valid request refused, the
``Allow`` header on 405. Checks that still fail, and why: docs/API.md ("The contract")."""

import os
import tempfile

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from schemathesis.checks import positive_data_acceptance

from app.main import create_app
from app.settings import Settings

_DATA = tempfile.TemporaryDirectory(prefix="dualarm-fuzz-")
APP = create_app(Settings(data_dir=_DATA.name, max_sweep_runs=20))
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


@schemathesis.serializer("application/gzip")  # a bundle's body (POST /api/imports): the bytes as they are
def _gzip(ctx, value) -> bytes:
    return value if isinstance(value, bytes) else str(value).encode()


@pytest.fixture(scope="module", autouse=True)
def lifespan():
    with TestClient(APP) as c:
        # Something to find: a run and a sweep, so that ids 1 and 2 exist.
        assert c.post("/api/runs", json={"action_space": "joint_position", "clearance_mm": 2, "seed": 0, "preset": "smoke"}).status_code == 201
        assert c.post("/api/sweeps", json={"base": {"preset": "smoke", "clearance_mm": 2, "action_space": "joint_position"}, "grid": {"seed": [1]}}).status_code == 201
        yield
    _DATA.cleanup()


# Bodies whose validity depends on more than one field or on the data (at most one of total_timesteps and
# epochs; a preset whose overrides must stay consistent; a grid whose combinations must each be a valid run;
# an evaluation's settings per kind; the JSON series needs a name where the CSV does not; an import's body must
# be a bundle, not any bytes; a report's clearance must be one of its study's): JSON Schema cannot say so, so a
# schema-valid request may be refused with a 422 naming the rule. docs/API.md lists them.
CROSS_FIELD_RULES = {("POST", "/api/runs"), ("POST", "/api/sweeps"), ("POST", "/api/runs/{run_id}/evaluations"),
                     ("GET", "/api/runs/{run_id}/metrics"), ("POST", "/api/studies"), ("POST", "/api/imports"),
                     ("GET", "/api/studies/{study_id}/report"), ("GET", "/api/studies/{study_id}/report/{panel}.csv")}


@schema.parametrize()
@settings(max_examples=int(os.environ.get("DUALARM_FUZZ_EXAMPLES", 25)), deadline=None, suppress_health_check=list(HealthCheck))
def test_the_openapi_document_is_the_contract(case):
    excluded = [positive_data_acceptance] if (case.method.upper(), case.path) in CROSS_FIELD_RULES else []
    case.call_and_validate(excluded_checks=excluded)  # every other check
