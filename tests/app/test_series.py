"""The metric series of a run being written: kept in memory and extended by its new points only, it must say
exactly what a computation from scratch says, after appends, after a resume that discards points and makes
them again (SQLite may reuse their row ids), and on both x axes."""

import numpy as np
import pytest

from app.services import Services
from app.services.curves import downsample
from storage.enqueue import enqueue_training
from storage import results
from storage.artifacts import LocalArtifactStore
from storage.db import Database
from worker.training.sinks import MetricPoint

SMOKE = {"action_space": "cartesian_impedance", "clearance_mm": 2.0, "seed": 0, "preset": "smoke"}
NAME = "train/episode_length"


def _write(db, run_id, steps, rng):
    with db.transaction() as s:
        results.append_points(s, run_id, [MetricPoint(NAME, float(rng.normal()), int(k), int(k) // 70, float(k) + rng.random())
                                          for k in steps], timesteps_done=int(steps[-1]))


@pytest.mark.parametrize("max_points", [50, 5000])
def test_an_extended_series_equals_one_computed_from_scratch(database_url, tmp_path, max_points):
    db = Database(database_url)
    store = LocalArtifactStore(tmp_path)
    live = Services(db, store, max_sweep_runs=10, worker_alive_s=10)
    run_id = enqueue_training(db, SMOKE).id
    rng = np.random.default_rng(0)

    def check():
        scratch = Services(db, store, max_sweep_runs=10, worker_alive_s=10)  # no cache: everything read afresh
        for x in ("env_steps", "epoch"):
            assert live.metrics.series_json(run_id, NAME, max_points=max_points, x=x) == \
                scratch.metrics.series_json(run_id, NAME, max_points=max_points, x=x)

    _write(db, run_id, np.arange(10, 2001, 10), rng)
    check()
    for start in range(2010, 4001, 500):  # a running run: new points, one batch at a time
        _write(db, run_id, np.arange(start, start + 491, 10), rng)
        check()
    with db.transaction() as s:  # a resume from a checkpoint at 3000 env steps: the points after it come again
        results.discard_points_after(s, run_id, 3000)
    check()
    _write(db, run_id, np.arange(3010, 4501, 10), rng)  # the same env steps as before, other values
    check()
    assert live.metrics._raws.get((run_id, NAME)).env_steps[-1] == 4500
    db.dispose()


def test_downsample_keeps_the_last_point_and_the_extremes_of_each_bucket():
    x = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 9])
    ids = np.arange(10)
    v = np.array([0.0, 5.0, 1.0, 2.0, -3.0, 4.0, 0.5, 0.5, 9.0, 1.0])
    assert downsample(x, ids, v, 5) == [  # bucket = x * 5 // 10: pairs
        {"x": 1, "value": 5.0, "min": 0.0, "max": 5.0}, {"x": 3, "value": 2.0, "min": 1.0, "max": 2.0},
        {"x": 5, "value": 4.0, "min": -3.0, "max": 4.0}, {"x": 7, "value": 0.5, "min": 0.5, "max": 0.5},
        {"x": 9, "value": 1.0, "min": 1.0, "max": 9.0},
    ]
    # several points at one x (the epoch axis): the last stored one is the bucket's value; order by (x, id)
    assert downsample(np.array([1, 1, 0]), np.array([7, 9, 8]), np.array([1.0, 2.0, 3.0]), 1) == [
        {"x": 1, "value": 2.0, "min": 1.0, "max": 3.0}]
    assert downsample(np.array([2, 1]), np.array([1, 2]), np.array([1.0, 2.0]), 10) == [
        {"x": 1, "value": 2.0, "min": 2.0, "max": 2.0}, {"x": 2, "value": 1.0, "min": 1.0, "max": 1.0}]
    assert downsample(np.array([], int), np.array([], int), np.array([]), 10) == []
