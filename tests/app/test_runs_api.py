"""Training runs through the REST API: create, list, filter, page, 422s, 404/409s, a finished run's model and curves, deletion, provenance, the config in effect, downsampling and the caches.
(FastAPI's TestClient, lifespan on, a real SQLite database and artifact store; fixtures in tests/app/conftest.py.)"""

import io

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import insert

from app.main import create_app
from jobs.config import TrainConfig
from storage.models import Job, MetricPoint

from tests.app.conftest import SMOKE, db_url_of, make_settings


def test_create_get_list_filter_sort_page(fresh):
    made = [fresh.post("/api/runs", json={**SMOKE, "seed": s, "action_space": a}).json()
            for s in range(3) for a in ("joint_position", "cartesian_impedance")]
    assert all(m["status"] == "queued" and m["progress"] == 0.0 for m in made)
    one = fresh.get(f"/api/runs/{made[0]['id']}").json()
    assert one["config"]["preset"] == "smoke" and one["total_timesteps"] == 300 and one["name"] == "joint_position-2mm-smoke-seed0"
    # the stored config is the training config's fields, not the queue's (priority, max_attempts)
    assert set(one["config"]) == set(TrainConfig.model_fields)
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
        ({**SMOKE, "preset": "huge"}, "preset", "'paper', 'fast', 'demos', 'recipe' or 'smoke'"),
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


def test_a_fine_tunes_source_must_be_a_training_run_of_the_same_policy_structure(fresh):
    """``init_from_run``: an unknown run, an evaluation, another action space or another network are refused with
    a 422 naming the field and what differs; nothing is queued then; a matching source is accepted."""
    source = fresh.post("/api/runs", json={**SMOKE, "normalize_observations": True}).json()["id"]
    evaluation = fresh.post(f"/api/runs/{source}/evaluations", json={"kind": "standard", "episodes": 1}).json()["id"]
    for body, words in [
        ({"init_from_run": 999}, "no such training run"),
        ({"init_from_run": evaluation}, "not a training run"),
        ({"init_from_run": source, "action_space": "joint_position"},
         "action_space: run 1 'cartesian_impedance', this run 'joint_position'"),
        ({"init_from_run": source}, "normalize_observations: run 1 True, this run False"),
        ({"init_from_run": source, "normalize_observations": True, "overrides": {"net_arch_pi": [8, 8]}},
         "net_arch_pi: run 1 [16, 16], this run [8, 8]"),
        ({"init_from_model": "final"}, "needs init_from_run"),
    ]:
        r = fresh.post("/api/runs", json={**SMOKE, **body})
        assert r.status_code == 422, r.text
        assert any(words in d["msg"] for d in r.json()["detail"]), (words, r.json()["detail"])
        base = {k: v for k, v in {**SMOKE, **body}.items() if k != "seed"}
        sweep = fresh.post("/api/sweeps", json={"base": base, "grid": {"seed": [0, 1]}})
        assert sweep.status_code == 422 and words in sweep.text, sweep.text
    assert fresh.get("/api/runs").json()["total"] == 1  # the sweeps queued none either
    r = fresh.post("/api/runs", json={**SMOKE, "normalize_observations": True, "init_from_run": source, "seed": 1})
    assert r.status_code == 201, r.text
    assert r.json()["name"].endswith(f"-norm-init{source}")


def test_a_fine_tune_of_a_finished_source_needs_the_model_it_names(fresh):
    """A source that has finished (here cancelled while queued) holds only the models it wrote or a bundle
    brought: a fine-tune naming another is a 422 on ``init_from_model`` at once (and in a sweep), not a run that
    fails when a worker takes it; a source still queued is accepted (its model may exist when the run starts)."""
    from jobs.artifacts import run_artifact_key

    source = fresh.post("/api/runs", json=SMOKE).json()["id"]
    queued = fresh.post("/api/runs", json={**SMOKE, "init_from_run": source, "seed": 1})
    assert queued.status_code == 201, queued.text
    fresh.post(f"/api/runs/{source}/cancel")
    fresh.post(f"/api/runs/{queued.json()['id']}/cancel")
    for model, words in [("best", "cancelled without a best model (it has no model"),
                         ("final", "cancelled without a final model (it has no model")]:
        body = {**SMOKE, "init_from_run": source, "init_from_model": model}
        r = fresh.post("/api/runs", json=body)
        assert r.status_code == 422, r.text
        assert [d["loc"][-1] for d in r.json()["detail"]] == ["init_from_model"], r.text
        assert words in r.text, r.text
        sweep = fresh.post("/api/sweeps", json={"base": {k: v for k, v in body.items() if k != "seed"}, "grid": {"seed": [0, 1]}})
        assert sweep.status_code == 422 and words in sweep.text, sweep.text
    fresh.app.state.services.store.put_bytes(run_artifact_key(source, "best"), b"a model file")
    r = fresh.post("/api/runs", json={**SMOKE, "init_from_run": source, "init_from_model": "final"})
    assert r.status_code == 422 and "it has the best model only" in r.text, r.text
    r = fresh.post("/api/runs", json={**SMOKE, "init_from_run": source, "init_from_model": "best"})
    assert r.status_code == 201, r.text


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


def test_a_recipe_run_gets_the_presets_options_and_its_config_says_which_are_its_own(fresh):
    """jobs/presets/recipe.toml: the options a request leaves out are the preset's for its action space; the
    config view takes those as the run's defaults, so that only what the request changed is marked."""
    body = {"action_space": "variable_impedance", "clearance_mm": 2.0, "seed": 3, "preset": "recipe", "bc_weight": 5.0,
            "overrides": {"gamma": 0.95}}
    run = fresh.post("/api/runs", json=body).json()
    assert run["name"].startswith("variable_impedance-2mm-recipe-seed3-demos100-share0.5-bc5-pre10000-dagger4-")
    config = run["config"]
    assert (config["demonstrations"], config["bc_weight"], config["dagger_rounds"], config["total_timesteps"]) == (100, 5.0, 4, 60_000)
    assert (config["overrides"]["gamma"], config["overrides"]["learning_rate_final"]) == (0.95, 1e-4)
    c = fresh.get(f"/api/runs/{run['id']}/config").json()
    assert (c["defaults"]["demonstrations"], c["defaults"]["bc_weight"], c["defaults"]["q_filter"]) == (100, 20.0, False)
    assert set(c["changed"]) == {"bc_weight", "sac.gamma"}  # the anneal and the 60k budget are the preset's own
    assert (c["preset_defaults"]["sac"]["learning_rate_final"], c["preset_defaults"]["budget"]["total_timesteps"]) == (1e-4, 60_000)
    assert "run" not in c["preset"] and "run_for" not in c["preset_defaults"]  # shown as the run's options instead
    meta = fresh.get("/api/meta").json()["preset_run_options"]
    assert meta["recipe"]["joint_position"]["overrides"] == {"learning_rate_final": 3e-4, "learning_rate_final_at": 0.9}
    assert meta["paper"] == {"joint_position": {}, "cartesian_impedance": {}, "variable_impedance": {}}
    # a rule the request breaks with the preset's options: the 422 names the field and says what the preset gave
    bad = fresh.post("/api/runs", json={**body, "demonstrations": 0})
    assert bad.status_code == 422
    detail = bad.json()["detail"][0]
    assert "demo_batch_share=0.5 needs demonstrations > 0" in detail["msg"]
    assert "the recipe preset gives a variable_impedance run demonstrations=100" in detail["msg"]


def test_a_runs_config_is_typed_and_an_old_one_still_lists(fresh):
    from jobs.config import TrainConfig
    from storage import queue
    from storage.db import Database

    run = fresh.post("/api/runs", json=SMOKE).json()
    assert set(run["config"]) == set(TrainConfig.model_fields)  # every field, defaults too
    schema = fresh.get("/openapi.json").json()["components"]["schemas"]["RunOut"]["properties"]["config"]
    assert {"$ref": "#/components/schemas/TrainConfig"} in schema["anyOf"]
    db = Database(db_url_of(fresh))
    try:  # a row as an older version stored it: a field today's model does not know
        old = queue.enqueue(db, "train", {**SMOKE, "retired_option": 1}, labels={"action_space": SMOKE["action_space"]}).id
    finally:
        db.dispose()
    got = fresh.get(f"/api/runs/{old}")
    assert got.status_code == 200 and got.json()["config"]["retired_option"] == 1
    assert old in [r["id"] for r in fresh.get("/api/runs").json()["items"]]


def test_100k_points_are_downsampled_keeping_peaks(fresh):
    from storage.db import Database

    run_id = fresh.post("/api/runs", json=SMOKE).json()["id"]
    settings_db = Database(db_url_of(fresh), migrate=False)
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
    other = Database(db_url_of(fresh), migrate=False)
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
