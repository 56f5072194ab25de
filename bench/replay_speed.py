"""Opening a replay link: first-time `.viser` generation vs the cached answer, for a 400-step episode.

    .venv/bin/python bench/replay_speed.py [--steps 400] [--repeats 5]

Records a real 400-step episode (joint position control, zero actions: the arms hold their start pose under
physics; the length is what matters here), stores it as an evaluation's recorded episode through the storage
layer, then asks the API (FastAPI's TestClient, in this process) for `/api/episodes/{id}/replay.viser`: the
first request generates the recording, the next ones read it from the artifact store. Also prints the size
and the time to open the page itself (`/replay/{id}`: the redirect plus viser's client).
"""

from __future__ import annotations

import argparse
import warnings
import platform
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient` is deprecated")
from fastapi.testclient import TestClient  # noqa: E402
from sqlalchemy import insert

import envs
from app.main import create_app
from app.settings import Settings
from storage.artifacts import LocalArtifactStore
from storage.db import Database
from storage.models import RecordedEpisode
from storage.enqueue import enqueue_evaluation, enqueue_training


def record(steps: int):
    env = gym.make(envs.ENV_ID, action_space="joint_position", clearance_mm=2.0, max_episode_steps=steps, terminate_on_success=False)
    env.reset(seed=0, options={"record": True, "disturbance_n": 20.0})
    for _ in range(steps):
        env.step(np.zeros(env.action_space.shape))
    rec = env.unwrapped.recording()
    env.close()
    return rec


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    rec = record(args.steps)
    print(f"machine: {platform.machine()} python {platform.python_version()}; episode of {rec.n_steps} steps")
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp), viser_port=0)
        db = Database(settings.resolved_database_url)
        store = LocalArtifactStore(settings.resolved_artifacts_dir)
        run = enqueue_training(db, {"action_space": "joint_position", "clearance_mm": 2, "seed": 0, "preset": "smoke"})
        ev = enqueue_evaluation(db, {"run_id": run.id, "kind": "disturbance", "settings": [20], "episodes": 1, "record": 1})
        key = f"evaluations/{ev.id}/episodes/bench.npz"
        store.put_bytes(key, rec.to_bytes())
        with db.transaction() as s:
            ep_id = s.execute(insert(RecordedEpisode).values(job_id=ev.id, run_id=run.id, setting=20.0, episode=0, artifact_key=key,
                                                             n_steps=rec.n_steps, success=False, meta=rec.meta).returning(RecordedEpisode.id)).scalar_one()
        db.dispose()
        with TestClient(create_app(settings)) as c:
            t = time.perf_counter()
            first = c.get(f"/api/episodes/{ep_id}/replay.viser")
            first_s = time.perf_counter() - t
            assert first.status_code == 200
            cached = []
            for _ in range(args.repeats):
                t = time.perf_counter()
                assert c.get(f"/api/episodes/{ep_id}/replay.viser").status_code == 200
                cached.append(time.perf_counter() - t)
            t = time.perf_counter()
            page = c.get(f"/replay/{ep_id}")
            page_s = time.perf_counter() - t
            assert page.status_code == 200
    print(f"first request (generate {rec.n_steps + 1} frames, store): {first_s:.2f} s, {len(first.content) / 2**20:.2f} MiB")
    print(f"cached request: median {1000 * float(np.median(cached)):.1f} ms over {args.repeats}; ratio first/cached {first_s / float(np.median(cached)):.0f}")
    print(f"/replay/{{id}} page (redirect + viser client, {len(page.content) / 2**20:.2f} MiB): {1000 * page_s:.1f} ms")


if __name__ == "__main__":
    main()
