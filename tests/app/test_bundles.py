"""Bundles through the REST API: a real worker's finished run and its recorded evaluation (tests/conftest.py's
``trained_run``) exported from one service and imported into a fresh one, on SQLite and on PostgreSQL: the
records, the replays and the models come back the same under new ids; what had not finished is queued again;
a bundle taken in twice is a 409; a damaged or foreign one a 422 that writes nothing."""

import gzip
import io
import json
import tarfile

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from tests.app.conftest import SMOKE, make_settings

RUN_FIELDS = ("status", "config", "action_space", "clearance_mm", "seed", "preset", "timesteps_done", "total_timesteps",
              "latest_success_rate", "attempts", "created_at", "started_at", "finished_at", "provenance")


def _bundle(client, path: str) -> bytes:
    r = client.get(path)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/gzip"
    return r.content


def _members(data: bytes) -> dict[str, bytes]:
    with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
        return {m.name: tar.extractfile(m).read() for m in tar.getmembers() if m.isfile()}


def _pack(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return buf.getvalue()


def _import(client, data: bytes, status: int = 201):
    r = client.post("/api/imports", content=data, headers={"content-type": "application/gzip"})
    assert r.status_code == status, r.text
    return r.json()


def _series(client, run_id: int) -> dict[str, list]:
    names = [m["name"] for m in client.get(f"/api/runs/{run_id}/metric-names").json()]
    assert names
    return {n: client.get(f"/api/runs/{run_id}/metrics", params={"name": n, "max_points": 10_000}).json()["points"] for n in names}


def test_a_run_bundle_comes_back_the_same_under_new_ids(client, finished, fresh_on):
    _, run_id, eval_id = finished
    data = _bundle(client, f"/api/runs/{run_id}/bundle?models=all")
    manifest = json.loads(_members(data)["manifest.json"])
    assert manifest["format"] == "dualarm-bundle" and manifest["of"] == {"runs": [run_id]} and manifest["models"] == "all"
    keys = {f["key"] for f in manifest["files"]}
    assert f"runs/{run_id}/model.zip" in keys and not any("/checkpoints/latest/" in k or k.endswith(".viser") for k in keys)

    row = _import(fresh_on, data)
    new_run, new_eval = row["job_ids"][str(run_id)], row["job_ids"][str(eval_id)]
    assert row["study_id"] is None and row["summary"]["requeued"] == [] and row["summary"]["files"] == len(keys)
    old, new = client.get(f"/api/runs/{run_id}").json(), fresh_on.get(f"/api/runs/{new_run}").json()
    assert {k: new[k] for k in RUN_FIELDS} == {k: old[k] for k in RUN_FIELDS}
    assert new["result"] == {**old["result"], "model_key": f"runs/{new_run}/model.zip"}
    assert _series(fresh_on, new_run) == _series(client, run_id)
    old_ev, new_ev = client.get(f"/api/evaluations/{eval_id}").json(), fresh_on.get(f"/api/evaluations/{new_eval}").json()
    assert new_ev["run_id"] == new_run and new_ev["config"] == {**old_ev["config"], "run_id": new_run}
    drop = ("id", "job_id", "recorded_episode_id", "replay_url")
    assert [{k: v for k, v in e.items() if k not in drop} for e in new_ev["episodes"]] == \
           [{k: v for k, v in e.items() if k not in drop} for e in old_ev["episodes"]]
    assert new_ev["summary"] == old_ev["summary"]
    # the recorded episodes replay from the imported files; the models download byte for byte
    old_eps, new_eps = client.get(f"/api/runs/{run_id}/episodes").json(), fresh_on.get(f"/api/runs/{new_run}/episodes").json()
    assert len(new_eps) == len(old_eps) == 2
    for o, n in zip(old_eps, new_eps):
        assert fresh_on.get(f"/api/episodes/{n['id']}").json()["trajectory"] == client.get(f"/api/episodes/{o['id']}").json()["trajectory"]
    for checkpoint in ("final", "best"):
        a = client.get(f"/api/runs/{run_id}/model", params={"checkpoint": checkpoint})
        b = fresh_on.get(f"/api/runs/{new_run}/model", params={"checkpoint": checkpoint})
        assert (a.status_code, b.status_code, b.content == a.content) == (a.status_code, a.status_code, True), checkpoint
    assert fresh_on.get(f"/api/imports/{row['id']}").json() == row and fresh_on.get("/api/imports").json() == [row]
    # taken in once: the same bundle again is a 409 naming the jobs it made, and adds nothing
    again = _import(fresh_on, data, status=409)["detail"]
    assert row["bundle_id"] in again and f"{run_id} -> {new_run}" in again
    assert fresh_on.get("/api/runs").json()["total"] == 1


def test_models_needed_carries_no_model_when_nothing_is_queued(client, finished, fresh):
    _, run_id, _ = finished
    data = _bundle(client, f"/api/runs/{run_id}/bundle")
    assert not any(k.endswith("model.zip") for k in _members(data))
    new_run = _import(fresh, data)["job_ids"][str(run_id)]
    assert fresh.get(f"/api/runs/{new_run}/model").status_code == 404  # no artifact row names a file left behind
    assert fresh.get(f"/api/runs/{new_run}").json()["status"] == "succeeded"


def test_an_unfinished_run_travels_as_its_request_and_is_queued_again(fresh, tmp_path):
    run = fresh.post("/api/runs", json=SMOKE).json()
    data = _bundle(fresh, f"/api/runs/{run['id']}/bundle")
    with TestClient(create_app(make_settings(tmp_path / "other"))) as other:
        row = _import(other, data)
        new = other.get(f"/api/runs/{row['job_ids'][str(run['id'])]}").json()
        assert row["summary"]["requeued"] == [new["id"]] and row["summary"]["cancelled"] == []
        assert new["status"] == "queued" and new["config"] == run["config"] and new["timesteps_done"] == 0



def test_an_import_that_cancels_the_unfinished_queues_nothing_and_cancels_their_study(fresh, tmp_path):
    run = fresh.post("/api/runs", json=SMOKE).json()
    study = fresh.post("/api/studies", json={"study": "smoke", "name": "to carry", "overrides": {"grid": {"seed": [5]}}})
    assert study.status_code == 201, study.text
    study = study.json()
    run_bundle = _bundle(fresh, f"/api/runs/{run['id']}/bundle")
    study_bundle = _bundle(fresh, f"/api/studies/{study['id']}/bundle")
    with TestClient(create_app(make_settings(tmp_path / "other"))) as other:
        r = other.post("/api/imports?unfinished=later", content=run_bundle, headers={"content-type": "application/gzip"})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "unfinished"], r.text
        assert other.get("/api/imports").json() == []  # nothing taken in
        row = other.post("/api/imports?unfinished=cancel", content=run_bundle, headers={"content-type": "application/gzip"}).json()
        new = other.get(f"/api/runs/{row['job_ids'][str(run['id'])]}").json()
        assert row["summary"]["cancelled"] == [new["id"]] and row["summary"]["requeued"] == []
        assert new["status"] == "cancelled" and new["config"] == run["config"] and new["finished_at"] is not None
        row = other.post("/api/imports?unfinished=cancel", content=study_bundle, headers={"content-type": "application/gzip"}).json()
        here = other.get(f"/api/studies/{row['study_id']}").json()
        assert here["status"] == "cancelled" and here["cancelled_at"] is not None
        assert len(here["run_ids"]) == len(study["run_ids"]) and sorted(row["summary"]["cancelled"]) == sorted(here["run_ids"])
        assert {other.get(f"/api/runs/{i}").json()["status"] for i in here["run_ids"]} == {"cancelled"}
        assert [r for r in other.get("/api/runs").json()["items"] if r["status"] == "queued"] == []


def _damaged(data: bytes):
    members = _members(data)
    manifest = json.loads(members["manifest.json"])
    model = next(k for k in members if k.endswith("/model.zip"))
    jobs = [json.loads(line) for line in members["records/jobs.jsonl"].splitlines()]
    yield "not a gzipped tar", b"this is not a bundle"
    yield "not a gzipped tar", gzip.compress(b"plain text, gzipped")
    yield "version must be 1", _pack({**members, "manifest.json": json.dumps({**manifest, "version": 2}).encode()})
    yield "format must be 'dualarm-bundle'", _pack({**members, "manifest.json": json.dumps({**manifest, "format": "x"}).encode()})
    yield "does not match its checksum", _pack({**members, model: members[model][:-1] + b"!"})
    yield "is in the manifest but not in the bundle", _pack({k: v for k, v in members.items() if k != model})
    yield "records/metric_points.jsonl holds", _pack({**members, "records/metric_points.jsonl": b""})
    bad = [{**j, "config": {**j["config"], "colour": "red"}} if j["kind"] == "train" else j for j in jobs]
    yield "colour", _pack({**members, "records/jobs.jsonl": b"".join(json.dumps(j).encode() + b"\n" for j in bad)})
    yield "the archive is cut or damaged", data[: len(data) // 2]


def test_a_damaged_bundle_is_a_422_saying_what_and_writes_nothing(client, finished, fresh, tmp_path):
    _, run_id, _ = finished
    data = _bundle(client, f"/api/runs/{run_id}/bundle?models=all")
    artifacts = make_settings(tmp_path).resolved_artifacts_dir
    for expected, bad in _damaged(data):
        detail = _import(fresh, bad, status=422)["detail"]
        assert detail[0]["loc"] == ["body"] and expected in detail[0]["msg"], (expected, detail)
        assert fresh.get("/api/runs").json()["total"] == 0 and fresh.get("/api/imports").json() == []
        assert not (artifacts / "runs").exists() and not (artifacts / "evaluations").exists(), expected
    _import(fresh, data)  # the sound bundle still goes in after them


def test_bundles_of_what_does_not_exist_are_404s_and_bad_models_a_422(fresh):
    assert fresh.get("/api/runs/999/bundle").status_code == 404
    assert fresh.get("/api/studies/999/bundle").status_code == 404
    assert fresh.get("/api/imports/5").status_code == 404
    r = fresh.get("/api/runs/1/bundle?models=some")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "models"]


@pytest.mark.parametrize("path", ["/api/runs/{run_id}/bundle", "/api/studies/{study_id}/bundle"])
def test_the_openapi_document_names_the_bundle_routes(fresh, path):
    doc = fresh.get("/openapi.json").json()
    assert "application/gzip" in doc["paths"][path]["get"]["responses"]["200"]["content"]
    assert "application/gzip" in doc["paths"]["/api/imports"]["post"]["requestBody"]["content"]


def test_an_evaluation_still_queued_travels_with_the_model_it_reads_and_runs_there(finished, tmp_path):
    """The default ``models=needed``: the queued evaluation's model goes with it, and a real worker of the
    importing service runs it from that file."""
    import shutil

    from worker.loop import Worker, WorkerOptions

    settings, run_id, _ = finished
    home = tmp_path / "home"
    shutil.copytree(settings.data_dir, home)  # the shared data dir stays as it is
    with TestClient(create_app(make_settings(home))) as c:
        queued = c.post(f"/api/runs/{run_id}/evaluations", json={"kind": "standard", "episodes": 2, "model": "final"}).json()
        data = _bundle(c, f"/api/runs/{run_id}/bundle")
    keys = {k for k in _members(data) if k.startswith("files/")}
    assert f"files/runs/{run_id}/model.zip" in keys and f"files/runs/{run_id}/checkpoints/best/model.zip" not in keys
    there = make_settings(tmp_path / "there")
    with TestClient(create_app(there)) as other:
        row = _import(other, data)
        new_eval, new_run = row["job_ids"][str(queued["id"])], row["job_ids"][str(run_id)]
        assert row["summary"]["requeued"] == [new_eval]
        Worker(WorkerOptions(database_url=there.resolved_database_url, artifacts_dir=there.resolved_artifacts_dir,
                             heartbeat_s=0.5, lease_s=5, poll_s=0.2, retry_backoff_s=0, exit_when_idle=True)).run()
        ev = other.get(f"/api/evaluations/{new_eval}").json()
        assert ev["status"] == "succeeded" and ev["run_id"] == new_run and ev["episodes_done"] == 2, ev  # from runs/<new_run>/model.zip
