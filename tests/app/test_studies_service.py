"""The study service's bookkeeping on a real database, jobs moved by hand through the queue (no workers): a
study with a failed run still finishes, its progress counts finished jobs whole, and the report's verdicts
wait for what is missing."""

import pytest

from app.services import Services
from storage import queue
from storage.artifacts import LocalArtifactStore
from storage.db import Database, upgrade


@pytest.fixture
def services(database_url, tmp_path):
    upgrade(database_url)
    db = Database(database_url)
    yield Services(db, LocalArtifactStore(tmp_path / "artifacts"), max_sweep_runs=50, worker_alive_s=30)
    db.dispose()


def _claim(db, kind):
    job = queue.claim(db, "w", lease_s=60, kinds=[kind])
    assert job is not None
    return job


def test_a_study_with_a_failed_run_finishes(services):
    db = services.db
    study = services.studies.create("smoke", name="f", overrides={"grid": {"action_space": ["joint_position"]}}, priority=0)
    assert study.evaluations_planned == 5 and study.status == "queued" and study.progress == 0.0  # 3 at 2 mm, 2 at 0.5 mm
    first = _claim(db, "train")
    assert queue.fail(db, first.id, "w", "boom", retry=False) == "failed"
    second = _claim(db, "train")
    assert queue.complete(db, second.id, "w")
    study = services.studies.get(study.id)
    assert study.runs == {"failed": 1, "succeeded": 1} and study.status == "queued"
    assert study.evaluations_planned == len(study.evaluation_ids) == (3 if second.clearance_mm == 2.0 else 2)
    assert study.progress == pytest.approx(2 / (2 + study.evaluations_planned))
    report = services.studies.report(study.id)
    assert report["panels"]["learning"]["verdict"] == "pending"
    assert any(f"run {first.id}" in m and "failed" in m for m in report["panels"]["learning"]["missing"])
    while (job := queue.claim(db, "w", lease_s=60, kinds=["evaluate"])) is not None:
        assert queue.complete(db, job.id, "w")
    study = services.studies.get(study.id)
    assert study.status == "finished" and study.progress == 1.0
    # cancelling a finished study changes no job
    assert services.studies.cancel(study.id).runs == {"failed": 1, "succeeded": 1}


def test_the_q_desired_panel_shows_the_largest_recorded_push(services, make_env):
    from jobs.artifacts import reference_key
    from storage import results

    db, store = services.db, services.store
    study = services.studies.create("smoke", name="q", priority=0, overrides={
        "grid": {"action_space": ["joint_position"], "clearance_mm": [2.0]},
        "evaluations": {"disturbance": {"record": 3, "episodes": 3}, "peg_offset": None, "transfer": None}})
    run = _claim(db, "train")
    assert queue.complete(db, run.id, "w")
    evaluation = _claim(db, "evaluate")
    env = make_env(action_space="joint_position", clearance_mm=2.0, max_episode_steps=20)
    for episode, force in enumerate((5.0, 30.0, 12.0)):  # real recordings of a real env, one per push
        env.reset(seed=episode, options={"disturbance_n": force, "record": True})
        for _ in range(20):
            env.step(env.action_space.sample() * 0.0)
        key = f"evaluations/{evaluation.id}/episodes/setting40_episode{episode}.npz"
        recording = env.unwrapped.recording()
        size = store.put_bytes(key, recording.to_bytes())
        env.reset(seed=episode, options={"disturbance_n": 0.0, "record": True})  # its undisturbed reference
        for _ in range(20):
            env.step(env.action_space.sample() * 0.0)
        store.put_bytes(reference_key(key), env.unwrapped.recording().to_bytes())
        row = {"setting": 40.0, "episode": episode, "seed": episode, "success": False, "episode_length": 20, "first_success_step": None,
               "final_goal_distance_mm": 100.0, "ee_offset_mm": 1.0, "physical_success": False, "max_penetration_mm": 0.0,
               "max_penetration_inserted_mm": 0.0, "disturbance_n": force}
        with db.transaction() as s:
            results.record_episode(s, evaluation.id, run.id, row, episodes_done=episode + 1, recording=(key, size, 20, {}))
    assert queue.complete(db, evaluation.id, "w")
    panel = services.studies.report(study.id)["panels"]["q_desired"]
    assert panel["data"]["disturbance_n"] == 30.0  # the largest of the three
    assert len(panel["data"]["steps"]) == 20 and panel["data"]["window"] == [10, 20]
    # the same (zero) action with and without the push: q_desired never departs from the reference's, and the
    # run has no evaluation: no reaction, and nothing that could refute one
    assert panel["data"]["reaction"]["departure_rad"] == 0.0 and len(panel["data"]["reference"]) == 2
    assert panel["verdict"] == "inconclusive" and f"run {run.id} did not converge" in panel["claims"][0]["why"]


def test_a_study_reuses_the_runs_it_would_train_and_only_those(services):
    """``reuse_runs``: a run with exactly a grid point's config and in no study is that point's run (a trained one
    gets its evaluations at once, a queued one when it succeeds); any other run is left alone."""
    from jobs.study import plan

    db = services.db
    one_space = {"grid": {"action_space": ["joint_position"]}}  # 2 runs: 2 mm (3 evaluations) and 0.5 mm (2)
    at_2mm, at_05mm = (c.model_dump(mode="json") for c in plan("smoke", one_space, max_runs=50).runs)
    trained = services.runs.create(at_2mm, priority=0, max_attempts=3)
    assert queue.complete(db, _claim(db, "train").id, "w")
    waiting = services.runs.create(at_05mm, priority=0, max_attempts=3)
    others = [services.runs.create({**at_2mm, "seed": 7}, priority=0, max_attempts=3),  # another config
              services.runs.create({**at_05mm, "initial_offset": 0.05}, priority=0, max_attempts=3)]
    failed = services.runs.create(at_2mm, priority=0, max_attempts=1)  # the same config, but it failed: not reused
    with db.transaction() as s:
        s.get(type(trained), failed.id).status = "failed"

    study = services.studies.create("smoke", name="r", overrides=one_space, priority=0, reuse_runs=True)
    assert sorted(study.run_ids) == sorted([trained.id, waiting.id])  # nothing new queued
    assert study.runs == {"succeeded": 1, "queued": 1}
    assert len(study.evaluation_ids) == 3  # the trained run's, queued now
    evaluations = [queue.get_job(db, i) for i in study.evaluation_ids]
    assert {e.run_id for e in evaluations} == {trained.id} and {e.study_id for e in evaluations} == {study.id}
    # the queued one gets its own when it succeeds, as a run of the study
    assert queue.claim(db, "w", lease_s=60, kinds=["train"]).id == waiting.id
    assert queue.complete(db, waiting.id, "w")
    assert len(services.studies.get(study.id).evaluation_ids) == 5
    # the others are no study's; a second study with reuse takes nothing already taken
    assert all(services.runs.get(o.id).study_id is None for o in [*others, failed])
    second = services.studies.create("smoke", name="r2", overrides=one_space, priority=0, reuse_runs=True)
    assert not {trained.id, waiting.id} & set(second.run_ids) and len(second.run_ids) == 2
    # without it, a study trains every point again
    third = services.studies.create("smoke", name="r3", overrides={"grid": {"action_space": ["joint_position"], "seed": [7]}},
                                    priority=0)
    assert others[0].id not in third.run_ids
