"""Idempotency keys on the creates: a retry creates once, concurrent creates with one key create once, expired keys.
(FastAPI's TestClient, lifespan on, a real SQLite database and artifact store; fixtures in tests/app/conftest.py.)"""

import threading

from tests.app.conftest import SMOKE, db_url_of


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
    db = Database(db_url_of(c), migrate=False)
    try:
        with db.transaction() as s:  # as if it had been used 25 hours ago
            s.execute(update(IdempotencyKey).values(created_at=dt.datetime.now(dt.timezone.utc) - dt.timedelta(hours=25)))
    finally:
        db.dispose()
    second = c.post("/api/runs", json=SMOKE, headers={"Idempotency-Key": "old"}).json()
    assert second["id"] != first["id"] and _count_jobs(c) == 2
