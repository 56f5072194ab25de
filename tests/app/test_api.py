"""The REST API through FastAPI's TestClient (lifespan on, a real SQLite database and artifact store). The data
of one real smoke run and one recorded evaluation come from a real worker; bulk metric points for the
downsampling tests are written through the storage layer."""

import io
import subprocess
import sys
import threading

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import insert

from app.main import create_app
from app.settings import Settings
from storage.models import Job, MetricPoint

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


def test_create_get_list_filter_sort_page(fresh):
    made = [fresh.post("/api/runs", json={**SMOKE, "seed": s, "action_space": a}).json()
            for s in range(3) for a in ("joint_position", "cartesian_impedance")]
    assert all(m["status"] == "queued" and m["progress"] == 0.0 for m in made)
    one = fresh.get(f"/api/runs/{made[0]['id']}").json()
    assert one["config"]["preset"] == "smoke" and one["total_timesteps"] == 300 and one["name"] == "joint_position-2mm-smoke-seed0"
    page = fresh.get("/api/runs", params={"limit": 2, "offset": 1, "sort": "id"}).json()
    assert page["total"] == 6 and [r["id"] for r in page["items"]] == [made[1]["id"], made[2]["id"]]
    jp = fresh.get("/api/runs", params={"action_space": "joint_position", "sort": "-seed"}).json()
    assert jp["total"] == 3 and [r["seed"] for r in jp["items"]] == [2, 1, 0]
    assert fresh.get("/api/runs", params={"status": "running"}).json()["total"] == 0
    both = fresh.get("/api/runs", params=[("action_space", "joint_position"), ("action_space", "cartesian_impedance")]).json()
    assert both["total"] == 6
    bad = fresh.get("/api/runs", params={"sort": "-colour"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "sort"] and "latest_success_rate" in bad.json()["detail"][0]["msg"]


@pytest.mark.parametrize(
    "body, field, words",
    [
        ({**SMOKE, "clearance_mm": 20}, "clearance_mm", "less than or equal to 10"),
        ({**SMOKE, "clearance_mm": 0}, "clearance_mm", "greater than 0"),
        ({**SMOKE, "action_space": "torque"}, "action_space", "'joint_position', 'cartesian_impedance' or 'variable_impedance'"),
        ({**SMOKE, "seed": -1}, "seed", "greater than or equal to 0"),
        ({**SMOKE, "preset": "huge"}, "preset", "'paper', 'fast', 'demos' or 'smoke'"),
        ({**SMOKE, "total_timesteps": 0}, "total_timesteps", "greater than or equal to 1"),
        ({**SMOKE, "epochs": 10**9}, "epochs", "less than or equal to"),
        ({**SMOKE, "colour": "red"}, "colour", "Extra inputs are not permitted"),
        ({**SMOKE, "overrides": {"learning_rat": 1}}, "learning_rat", "Extra inputs are not permitted"),
        ({**SMOKE, "priority": 10**6}, "priority", "less than or equal to 1000"),
    ],
)
def test_bad_runs_get_422_naming_the_field(fresh, body, field, words):
    r = fresh.post("/api/runs", json=body)
    assert r.status_code == 422
    detail = r.json()["detail"]
    assert any(d["loc"][-1] == field and words in d["msg"] for d in detail), detail
    assert fresh.get("/api/runs").json()["total"] == 0  # nothing queued


def test_unknown_ids_404_and_impossible_transitions_409(fresh, finished):
    assert fresh.get("/api/runs/12345").status_code == 404
    assert fresh.get("/api/runs/12345").json()["detail"] == "no run with id 12345"
    for path in ("/api/evaluations/5", "/api/episodes/5", "/api/sweeps/5", "/api/runs/5/model", "/api/runs/5/metrics?name=x"):
        assert fresh.get(path).status_code == 404, path
    assert fresh.post("/api/runs/5/cancel").status_code == 404
    assert fresh.get("/api/runs/0").status_code == 422
    run = fresh.post("/api/runs", json=SMOKE).json()
    assert fresh.get(f"/api/runs/{run['id']}/model").status_code == 404  # not trained yet
    assert fresh.delete(f"/api/runs/{run['id']}").status_code == 409  # still queued
    r = fresh.post(f"/api/runs/{run['id']}/cancel")
    assert r.status_code == 202 and r.json()["status"] == "cancelled"
    r = fresh.post(f"/api/runs/{run['id']}/cancel")
    assert r.status_code == 409 and "already cancelled" in r.json()["detail"]
    assert fresh.delete(f"/api/runs/{run['id']}").status_code == 204
    assert fresh.get(f"/api/runs/{run['id']}").status_code == 404


def test_a_finished_run_its_model_curves_and_csv(client, finished):
    from stable_baselines3 import SAC

    _, run_id, _ = finished
    run = client.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "succeeded" and run["progress"] == 1.0 and run["timesteps_done"] == 300
    assert run["latest_success_rate"] is not None and run["duration_s"] > 0
    r = client.get(f"/api/runs/{run_id}/model")
    assert r.status_code == 200 and r.headers["content-type"] == "application/zip"
    model = SAC.load(io.BytesIO(r.content))
    assert model.observation_space["desired_goal"].shape == (6,)
    r = client.get(f"/api/runs/{run_id}/model", params={"checkpoint": "best"})  # a smoke run never inserts: no best model
    assert r.status_code == 404 and "none of its evaluations has inserted" in r.json()["detail"]
    assert client.get(f"/api/runs/{run_id}/model", params={"checkpoint": "latest"}).status_code == 200
    assert client.get(f"/api/runs/{run_id}/model", params={"checkpoint": "../../etc"}).status_code == 422
    names = {m["name"]: m["points"] for m in client.get(f"/api/runs/{run_id}/metric-names").json()}
    assert names["train/episode_success"] == 10 and names["eval/success_rate"] == 5
    series = client.get(f"/api/runs/{run_id}/metrics", params={"name": "success_rate"}).json()
    assert series["name"] == "eval/success_rate" and [p["x"] for p in series["points"]] == [60, 120, 180, 240, 300]
    by_epoch = client.get(f"/api/runs/{run_id}/metrics", params={"name": "success_rate", "x": "epoch"}).json()
    assert [p["x"] for p in by_epoch["points"]] == [2, 4, 6, 8, 10]
    csv = client.get(f"/api/runs/{run_id}/metrics", params={"format": "csv"}).text.splitlines()
    assert csv[0] == "name,env_steps,epoch,wall_time_s,value,code" and len(csv) == 1 + sum(names.values())
    code = client.get(f"/api/runs/{run_id}").json()["provenance"]["code"]
    assert code.startswith(("git:", "dualarm")) and all(line.endswith("," + code) for line in csv[1:])  # provenance kept
    r = client.get(f"/api/runs/{run_id}/metrics", params={"name": "no_such"})
    assert r.status_code == 422 and "eval/success_rate" in r.json()["detail"][0]["msg"]
    assert client.get(f"/api/runs/{run_id}/metrics").status_code == 422  # JSON needs a name


def test_deleting_a_finished_run_removes_its_evaluations_episodes_rows_and_files(finished, tmp_path):
    import shutil

    from sqlalchemy import func, select

    from storage.db import Database
    from storage.models import Artifact, EvaluationEpisode, RecordedEpisode

    settings, run_id, evaluation_id = finished
    shutil.copytree(settings.data_dir, tmp_path / "copy")  # the module's run stays for the other tests
    copy = make_settings(tmp_path / "copy")
    artifacts = copy.resolved_artifacts_dir
    with TestClient(create_app(copy)) as c:
        episodes = c.get(f"/api/runs/{run_id}/episodes").json()
        assert episodes and (artifacts / f"runs/{run_id}/model.zip").is_file() and (artifacts / f"evaluations/{evaluation_id}").is_dir()
        assert c.delete(f"/api/runs/{run_id}").status_code == 204
        assert c.get(f"/api/runs/{run_id}").status_code == 404
        assert c.get(f"/api/evaluations/{evaluation_id}").status_code == 404
        assert c.get(f"/api/episodes/{episodes[0]['id']}").status_code == 404
        assert c.delete(f"/api/runs/{run_id}").status_code == 404
    assert not (artifacts / f"runs/{run_id}").exists() and not (artifacts / f"evaluations/{evaluation_id}").exists()
    db = Database(copy.resolved_database_url, migrate=False)
    with db.read() as s:
        for table in (Job, MetricPoint, EvaluationEpisode, RecordedEpisode, Artifact):
            assert s.scalar(select(func.count()).select_from(table)) == 0, table.__tablename__
    db.dispose()


def test_runs_and_evaluations_record_what_produced_them(client, finished):
    import importlib.metadata
    import platform
    import socket
    import subprocess as sp

    _, run_id, evaluation_id = finished
    commit = sp.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    for path in (f"/api/runs/{run_id}", f"/api/evaluations/{evaluation_id}"):
        p = client.get(path).json()["provenance"]
        assert p["code"].startswith(f"git:{commit}")  # this checkout ran it (+dirty while it has changes)
        assert p["torch"] == importlib.metadata.version("torch") and p["pybullet"] == importlib.metadata.version("pybullet")
        assert p["stable-baselines3"] == importlib.metadata.version("stable-baselines3")
        assert p["python"] == platform.python_version() and p["host"] == socket.gethostname()
        assert p["device"] == "cpu" and p["torch_threads"] == 1 and p["worker"]


def test_a_runs_config_in_effect_marks_what_differs_from_the_defaults(fresh):
    run = fresh.post("/api/runs", json={**SMOKE, "demonstrations": 3, "total_timesteps": 600,
                                        "overrides": {"net_arch_pi": [8, 8], "eval_episodes": 1}}).json()
    c = fresh.get(f"/api/runs/{run['id']}/config").json()
    assert c["config"]["demonstrations"] == 3 and c["defaults"]["demonstrations"] == 0
    assert c["preset"]["sac"]["net_arch_pi"] == [8, 8] and c["preset_defaults"]["sac"]["net_arch_pi"] == [16, 16]
    assert c["preset"]["eval"]["episodes"] == 1 and c["preset"]["budget"]["total_timesteps"] == 600
    assert set(c["changed"]) == {"demonstrations", "total_timesteps", "sac.net_arch_pi", "eval.episodes", "budget.total_timesteps"}
    assert fresh.get("/api/runs/424242/config").status_code == 404


def test_100k_points_are_downsampled_keeping_peaks(fresh):
    from storage.db import Database

    run_id = fresh.post("/api/runs", json=SMOKE).json()["id"]
    settings_db = Database(_db_url(fresh), migrate=False)
    values = np.sin(np.arange(100_000) / 5000.0)
    values[42_424] = 7.0  # one spike must survive downsampling
    with settings_db.transaction() as s:
        s.execute(insert(MetricPoint), [{"job_id": run_id, "name": "train/episode_length", "env_steps": i + 1, "epoch": i + 1,
                                         "wall_time_s": float(i), "value": float(v)} for i, v in enumerate(values)])
    settings_db.dispose()
    out = fresh.get(f"/api/runs/{run_id}/metrics", params={"name": "train/episode_length", "max_points": 500}).json()
    pts = out["points"]
    assert out["downsampled"] and out["total_points"] == 100_000 and 450 <= len(pts) <= 500
    assert pts[-1]["x"] == 100_000 and pts[-1]["value"] == pytest.approx(values[-1])
    assert max(p["max"] for p in pts) == 7.0 and min(p["min"] for p in pts) == pytest.approx(values.min())
    assert all(a["x"] < b["x"] for a, b in zip(pts, pts[1:]))
    spike = next(p for p in pts if p["max"] == 7.0)
    assert spike["value"] != 7.0 and spike["min"] <= spike["value"] <= spike["max"]  # last value plus the band
    again = fresh.get(f"/api/runs/{run_id}/metrics", params={"name": "train/episode_length", "max_points": 500}).json()
    assert again == out


def _db_url(client) -> str:
    return client.app.state.settings.resolved_database_url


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

    db = Database(_db_url(fresh), migrate=False)
    a, b = sweep["run_ids"][0], sweep["run_ids"][1]  # joint_position seeds 0 and 1
    with db.transaction() as s:
        for job_id, vals in ((a, [0.0, 0.2, 0.4]), (b, [0.0, 0.4, 0.8])):
            s.execute(insert(MetricPoint), [{"job_id": job_id, "name": "eval/success_rate", "env_steps": 1000 * (i + 1), "epoch": i + 1,
                                             "wall_time_s": 0.0, "value": v} for i, v in enumerate(vals)])
    db.dispose()
    curves = fresh.get(f"/api/sweeps/{sweep['id']}/curves", params={"name": "success_rate", "points": 3}).json()
    assert curves["group_keys"] == ["action_space"]
    jp = next(g for g in curves["groups"] if g["group"] == {"action_space": "joint_position"})
    assert jp["run_ids"] == sweep["run_ids"][:3]
    assert jp["x"] == [0.0, 1500.0, 3000.0]
    # at 1500 env steps the seeds are at 0.1 and 0.2 (halfway between their points); nothing before 1000
    assert jp["n"] == [0, 2, 2] and jp["mean"][1] == pytest.approx(0.15) and jp["std"][1] == pytest.approx(0.05)
    assert jp["mean"][2] == pytest.approx(0.6) and jp["std"][2] == pytest.approx(0.2)


def ev_clearance(client, run_id: int) -> float:
    return client.get(f"/api/runs/{run_id}").json()["config"]["clearance_mm"]


def test_evaluations_and_episodes(client, finished):
    _, run_id, ev_id = finished
    ev = client.get(f"/api/evaluations/{ev_id}").json()
    assert ev["status"] == "succeeded" and ev["run_id"] == run_id and ev["episodes_done"] == 4 and ev["progress"] == 1.0
    assert [s["setting"] for s in ev["summary"]] == [0.0, 25.0] and len(ev["episodes"]) == 4
    for e in ev["episodes"]:  # penetration and the physical rule per episode
        assert e["max_penetration_mm"] >= e["max_penetration_inserted_mm"] >= 0.0
        assert e["physical_success"] is (e["success"] and e["max_penetration_inserted_mm"] < 0.5 * ev_clearance(client, run_id))
    assert all(s["physical_success_rate"] is not None and s["max_penetration_mm"] is not None for s in ev["summary"])
    assert [e["id"] for e in client.get(f"/api/runs/{run_id}/evaluations").json()] == [ev_id]
    episodes = client.get(f"/api/runs/{run_id}/episodes").json()
    assert len(episodes) == 2 and all(e["replay_url"] == f"/replay/{e['id']}" for e in episodes)
    ep = client.get(f"/api/episodes/{episodes[1]['id']}").json()
    assert ep["n_steps"] == 30 and len(ep["trajectory"]["q"]) == 31 and ep["setting"] == 25.0
    assert any(ep["trajectory"]["disturbance_active"])
    r = client.post(f"/api/runs/{run_id}/evaluations", json={"kind": "disturbance"})
    assert r.status_code == 422 and "settings" in str(r.json()["detail"])
    r = client.post(f"/api/runs/{run_id}/evaluations", json={"kind": "standard", "run_id": run_id + 100})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "run_id"]
    r = client.post(f"/api/runs/{run_id}/evaluations", json={"kind": "peg_offset", "settings": [1, 2], "episodes": 3})
    assert r.status_code == 201 and r.json()["episodes_total"] == 6 and r.json()["status"] == "queued"
    assert client.post(f"/api/evaluations/{r.json()['id']}/cancel").json()["status"] == "cancelled"
    assert client.get(f"/api/runs/{ev_id}").status_code == 404  # an evaluation is not a run
    assert client.post("/api/runs/999/evaluations", json={"kind": "standard"}).status_code == 404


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


@pytest.fixture
def fresh_on(database_url, tmp_path):
    """A fresh API on SQLite and on PostgreSQL (where the cache check runs in the thread pool)."""
    with TestClient(create_app(make_settings(tmp_path, database_url=database_url))) as c:
        yield c


def test_cached_runs_pages_and_series_follow_every_write(fresh_on):
    """The runs page and the metric series are cached per API process; a change made anywhere else (a worker,
    another API process: here a second connection to the same database) shows on the very next request,
    and a page with a running run still gets its duration from the clock."""
    import time

    from storage import queue
    from storage.db import Database

    fresh = fresh_on
    svc = fresh.app.state.services
    computed = []
    page, series = svc.runs.page, svc.metrics.series_json
    svc.runs.page = lambda **q: computed.append("page") or page(**q)
    svc.metrics.series_json = lambda *a, **k: computed.append("series") or series(*a, **k)
    ids = [fresh.post("/api/runs", json={**SMOKE, "seed": s}).json()["id"] for s in (0, 1)]
    first = fresh.get("/api/runs").json()
    assert fresh.get("/api/runs").json() == first and computed == ["page"]  # the second answer came from the cache
    other = Database(_db_url(fresh), migrate=False)
    try:
        assert queue.claim(other, "elsewhere", 60).id == ids[0]
        running = {r["id"]: r for r in fresh.get("/api/runs").json()["items"]}[ids[0]]
        assert running["status"] == "running" and running["worker_id"] == "elsewhere" and computed == ["page"] * 2
        time.sleep(0.05)
        later = {r["id"]: r for r in fresh.get("/api/runs").json()["items"]}[ids[0]]
        assert computed == ["page"] * 2 and later["duration_s"] >= running["duration_s"] + 0.05  # cached, not frozen

        def points() -> dict:
            return fresh.get(f"/api/runs/{ids[0]}/metrics", params={"name": "success_rate", "max_points": 100}).json()

        assert points()["total_points"] == 0
        for step in (10, 20):  # what the worker's metric sink does: points and progress in one transaction
            with other.transaction() as s:
                s.execute(insert(MetricPoint).values(job_id=ids[0], name="eval/success_rate", env_steps=step, epoch=1,
                                                     wall_time_s=0.0, value=step / 20))
                queue.set_progress(s, ids[0], timesteps_done=step)
            got = points()
            assert got["total_points"] == step // 10 and got["points"][-1] == {"x": step, "value": step / 20, "min": step / 20, "max": step / 20}
        assert points() == got and computed.count("series") == 3
        assert fresh.get("/api/runs").json()["items"][-1]["timesteps_done"] == 20
        with other.transaction() as s:  # a delete by someone else
            s.execute(MetricPoint.__table__.delete())
            s.execute(Job.__table__.delete().where(Job.id == ids[1]))
        after = fresh.get("/api/runs").json()
        assert after["total"] == 1 and [r["id"] for r in after["items"]] == [ids[0]]
    finally:
        other.dispose()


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


def _count_jobs(client) -> int:
    return client.get("/api/runs", params={"limit": 1}).json()["total"]


def test_idempotency_keys_make_creates_safe_to_retry(fresh_on):
    c = fresh_on
    body = {**SMOKE, "seed": 7}
    first = c.post("/api/runs", json=body, headers={"Idempotency-Key": "run-a"})
    assert first.status_code == 201
    again = c.post("/api/runs", json=body, headers={"Idempotency-Key": "run-a"})
    assert again.status_code == 201 and again.json() == first.json()  # the first response, nothing created
    assert _count_jobs(c) == 1
    other = c.post("/api/runs", json={**body, "seed": 8}, headers={"Idempotency-Key": "run-a"})
    assert other.status_code == 422
    (err,) = other.json()["detail"]
    assert err["loc"] == ["header", "Idempotency-Key"] and err["input"] == "run-a" and "another request" in err["msg"]
    assert c.post("/api/runs", json=body).status_code == 201 and _count_jobs(c) == 2  # no key: a plain create
    # A rejected create records no key: the same key works once the body is right.
    assert c.post("/api/runs", json={**body, "clearance_mm": 0}, headers={"Idempotency-Key": "run-b"}).status_code == 422
    assert c.post("/api/runs", json=body, headers={"Idempotency-Key": "run-b"}).status_code == 201 and _count_jobs(c) == 3

    run_id = first.json()["id"]
    ev = {"kind": "peg_offset", "settings": [1], "episodes": 2}
    e1 = c.post(f"/api/runs/{run_id}/evaluations", json=ev, headers={"Idempotency-Key": "ev-a"})
    e2 = c.post(f"/api/runs/{run_id}/evaluations", json=ev, headers={"Idempotency-Key": "ev-a"})
    assert e1.status_code == e2.status_code == 201 and e1.json() == e2.json()
    assert len(c.get(f"/api/runs/{run_id}/evaluations").json()) == 1
    # The same body for another run is another request.
    assert c.post(f"/api/runs/{run_id + 1}/evaluations", json=ev, headers={"Idempotency-Key": "ev-a"}).status_code == 422

    sweep = {"base": {"preset": "smoke", "clearance_mm": 2, "action_space": "cartesian_impedance"}, "grid": {"seed": [1, 2]}}
    s1 = c.post("/api/sweeps", json=sweep, headers={"Idempotency-Key": "sw-a"})
    s2 = c.post("/api/sweeps", json=sweep, headers={"Idempotency-Key": "sw-a"})
    assert s1.status_code == s2.status_code == 201 and s1.json()["run_ids"] == s2.json()["run_ids"] and s1.json()["id"] == s2.json()["id"]
    assert _count_jobs(c) == 5
    assert c.post("/api/runs", json=body, headers={"Idempotency-Key": ""}).status_code == 422  # an empty key is no key


def test_concurrent_creates_with_one_key_create_once(fresh_on):
    """Eight clients send the same create with the same key at once (what retries racing the first try look
    like): one run is created and every client gets it."""
    c = fresh_on
    results = []

    def post():
        results.append(c.post("/api/runs", json={**SMOKE, "seed": 9}, headers={"Idempotency-Key": "race"}))

    threads = [threading.Thread(target=post) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert [r.status_code for r in results] == [201] * 8
    assert len({r.json()["id"] for r in results}) == 1 and _count_jobs(c) == 1


def test_expired_keys_are_free_again(fresh_on):
    import datetime as dt

    from sqlalchemy import update

    from storage.db import Database
    from storage.models import IdempotencyKey

    c = fresh_on
    first = c.post("/api/runs", json=SMOKE, headers={"Idempotency-Key": "old"}).json()
    db = Database(_db_url(c), migrate=False)
    try:
        with db.transaction() as s:  # as if it had been used 25 hours ago
            s.execute(update(IdempotencyKey).values(created_at=dt.datetime.now(dt.timezone.utc) - dt.timedelta(hours=25)))
    finally:
        db.dispose()
    second = c.post("/api/runs", json=SMOKE, headers={"Idempotency-Key": "old"}).json()
    assert second["id"] != first["id"] and _count_jobs(c) == 2
