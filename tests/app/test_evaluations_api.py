"""Evaluations and their episodes through the REST API.
(FastAPI's TestClient, lifespan on, a real SQLite database and artifact store; fixtures in tests/app/conftest.py.)"""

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
