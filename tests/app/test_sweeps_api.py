"""Sweeps through the REST API: grids, their limits, grouped curves.
(FastAPI's TestClient, lifespan on, a real SQLite database and artifact store; fixtures in tests/app/conftest.py.)"""

import pytest
from sqlalchemy import insert

from storage.models import MetricPoint

from tests.app.conftest import db_url_of


def test_sweeps_grid_limits_and_grouped_curves(fresh):
    body = {"name": "s", "base": {"preset": "smoke", "clearance_mm": 2},
            "grid": {"action_space": ["joint_position", "cartesian_impedance"], "seed": [0, 1, 2]}}
    r = fresh.post("/api/sweeps", json=body)
    assert r.status_code == 201
    sweep = r.json()
    assert len(sweep["run_ids"]) == 6 and sweep["status_counts"] == {"queued": 6}
    assert fresh.get("/api/runs", params={"sweep": sweep["id"]}).json()["total"] == 6
    too_big = {**body, "grid": {"seed": list(range(300))}}
    r = fresh.post("/api/sweeps", json=too_big)
    assert r.status_code == 422 and "300 runs" in r.json()["detail"][0]["msg"]
    huge = {**body, "base": {}, "grid": {k: list(range(250)) for k in ("seed", "clearance_mm", "initial_offset", "disturbance_n",
                                                               "peg_offset_mm", "action_space", "preset", "cartesian_orientation")}}
    r = fresh.post("/api/sweeps", json=huge)  # 250^8 runs: must not wrap around to a small (or negative) number
    assert r.status_code == 422 and "15258789062500000000 runs" in r.json()["detail"][0]["msg"]
    r = fresh.post("/api/sweeps", json={**body, "grid": {"colour": ["red"]}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "grid", "colour", "[key]"]  # pydantic names a key so
    r = fresh.post("/api/sweeps", json={**body, "grid": {"clearance_mm": [2, 50]}, "base": {"preset": "smoke", "action_space": "joint_position", "seed": 0}})
    assert r.status_code == 422 and "clearance_mm" in str(r.json()["detail"])
    assert fresh.get("/api/runs").json()["total"] == 6  # the refused sweeps queued nothing
    # Curves: two seeds of one group with known series -> mean and std on the common x-axis.
    from storage.db import Database

    db = Database(db_url_of(fresh), migrate=False)
    a, b = sweep["run_ids"][0], sweep["run_ids"][1]  # joint_position seeds 0 and 1
    with db.transaction() as s:
        for job_id, vals in ((a, [0.0, 0.2, 0.4]), (b, [0.0, 0.4, 0.8])):
            s.execute(insert(MetricPoint), [{"job_id": job_id, "name": "eval/success_rate", "env_steps": 1000 * (i + 1), "epoch": i + 1,
                                             "wall_time_s": 0.0, "value": v} for i, v in enumerate(vals)])
        s.execute(insert(MetricPoint), [{"job_id": a, "name": "eval/physical_success_rate", "env_steps": 1000 * (i + 1), "epoch": i + 1,
                                         "wall_time_s": 0.0, "value": v} for i, v in enumerate([0.0, 0.1, 0.2])])
    db.dispose()
    curves = fresh.get(f"/api/sweeps/{sweep['id']}/curves", params={"name": "success_rate", "points": 3}).json()
    assert curves["group_keys"] == ["action_space"]
    jp = next(g for g in curves["groups"] if g["group"] == {"action_space": "joint_position"})
    assert jp["run_ids"] == sweep["run_ids"][:3]
    assert jp["x"] == [0.0, 1500.0, 3000.0]
    # at 1500 env steps the seeds are at 0.1 and 0.2 (halfway between their points); nothing before 1000
    assert jp["n"] == [0, 2, 2] and jp["mean"][1] == pytest.approx(0.15) and jp["std"][1] == pytest.approx(0.05)
    assert jp["mean"][2] == pytest.approx(0.6) and jp["std"][2] == pytest.approx(0.2)
    # Without a name the curves are the physical success (the service's success; run a's alone), not the inserted share.
    default = fresh.get(f"/api/sweeps/{sweep['id']}/curves", params={"points": 3}).json()
    assert default["name"] == "eval/physical_success_rate"
    jp = next(g for g in default["groups"] if g["group"] == {"action_space": "joint_position"})
    assert jp["n"] == [0, 1, 1] and jp["mean"][2] == pytest.approx(0.2)  # run a alone has the series
