"""The evaluation function (training layer, no database) on a real smoke-trained SB3 model and the real env."""

import numpy as np
import pytest
from pydantic import ValidationError

from jobs.config import TrainConfig
from jobs.evaluation import EvaluationConfig
from worker.training.evaluation import evaluate, make_eval_env, summarize
from jobs.artifacts import run_artifact_key

SMOKE = TrainConfig(action_space="cartesian_impedance", clearance_mm=2.0, seed=0, preset="smoke")


@pytest.fixture(scope="module")
def model_and_env(trained_run):
    from stable_baselines3 import SAC

    settings, run_id, _ = trained_run  # the test run's one trained smoke model (conftest), trained with SMOKE
    env = make_eval_env(SMOKE.env_options(), SMOKE.resolved_preset().env.max_episode_steps)
    model = SAC.load(settings.resolved_artifacts_dir / run_artifact_key(run_id, "final"), env=env)
    yield model, env
    env.close()


def _run(model, env, **cfg):
    config = EvaluationConfig(run_id=1, **cfg)
    results, recordings = [], []
    finished = evaluate(model, env, config, on_episode=lambda r, rec, ref: (results.append(r), recordings.append(rec)))
    return finished, results, recordings


def test_peg_offset_and_transfer_change_the_episode_setting(model_and_env):
    model, env = model_and_env
    _, results, recs = _run(model, env, kind="peg_offset", settings=[0, 5], episodes=2, record=1)
    assert [(r.setting, r.episode, r.seed) for r in results] == [(0.0, 0, 0), (0.0, 1, 1), (5.0, 0, 0), (5.0, 1, 1)]
    assert [rec is not None for rec in recs] == [True, False, True, False]
    assert np.hypot(*recs[2].meta["peg_offset_m"]) * 1000 == pytest.approx(5.0)
    assert np.hypot(*recs[0].meta["peg_offset_m"]) == 0.0
    _, results, recs = _run(model, env, kind="transfer", episodes=1, record=1)
    assert recs[0].meta["config"]["controller_profile"] == "real_safe" and recs[0].meta["config"]["initial_offset"] == 0.05
    assert results[0].ee_offset_mm is None


def test_same_seed_same_start_across_settings_and_summary(model_and_env):
    model, env = model_and_env
    _, results, recs = _run(model, env, kind="disturbance", settings=[0, 40], episodes=1, record=1)
    np.testing.assert_allclose(recs[0].q[0], recs[1].q[0])  # the same start in every setting
    assert results[0].ee_offset_mm == pytest.approx(0.0, abs=1e-9) and results[1].ee_offset_mm > 1.0
    assert np.flatnonzero(recs[1].disturbance_active).tolist() == list(range(10, 30))  # [10, 40), cut at the 30-step end
    summary = summarize(results, "disturbance")
    assert [s["setting"] for s in summary] == [0.0, 40.0] and summary[1]["mean_ee_offset_mm"] == results[1].ee_offset_mm


def test_skips_finished_episodes_and_stops_on_request(model_and_env):
    model, env = model_and_env
    config = EvaluationConfig(run_id=1, kind="standard", episodes=3)
    seen = []
    assert not evaluate(model, env, config, on_episode=lambda r, rec, ref: seen.append(r.episode), stop_requested=lambda: len(seen) >= 1)
    assert seen == [0]
    assert evaluate(model, env, config, done=[(0.0, 0)], on_episode=lambda r, rec, ref: seen.append(r.episode))
    assert seen == [0, 1, 2]


@pytest.mark.parametrize(
    "cfg, field",
    [
        ({"kind": "disturbance"}, "settings"),
        ({"kind": "disturbance", "settings": [5000]}, "settings"),
        ({"kind": "peg_offset", "settings": [1, 1]}, "settings"),
        ({"kind": "standard", "episodes": 0}, "episodes"),
        ({"kind": "standard", "model": "newest"}, "model"),
        ({"kind": "standard", "record_all": True}, "record_all"),
    ],
)
def test_bad_evaluation_configs_name_the_field(cfg, field):
    with pytest.raises(ValidationError, match=field):
        EvaluationConfig(run_id=1, **cfg)


class _OracleModel:
    """The scripted oracle behind SB3's predict(): an evaluation whose episodes do insert."""

    def __init__(self, env) -> None:
        from envs.oracle import InsertionOracle

        self.env, self.oracle = env, InsertionOracle(env)

    def predict(self, obs, deterministic=True):
        if self.env.unwrapped._step_count == 0:  # a new episode
            self.oracle.reset()
        return self.oracle.act(), None


def test_disturbance_recovery_draws_forces_ends_at_success_and_measures_the_push():
    from worker.training.evaluation import disturbance_magnitude

    ci = TrainConfig(action_space="cartesian_impedance", clearance_mm=2.0, seed=0, preset="paper")  # 400-step episodes
    config = EvaluationConfig(run_id=1, kind="disturbance_recovery", settings=[30.0], episodes=2, cycles=2, seed=11, record=1)
    env = make_eval_env(ci.env_options(), ci.resolved_preset().env.max_episode_steps, config)
    try:
        assert env.unwrapped.config.terminate_on_success  # the protocol's episodes end at the first insertion
        results, recordings, references = [], [], []
        assert evaluate(_OracleModel(env), env, config,
                        on_episode=lambda r, rec, ref: (results.append(r), recordings.append(rec), references.append(ref)))
    finally:
        env.close()
    assert [r.episode for r in results] == [0, 1, 2, 3] and [r.seed for r in results] == [11, 12, 13, 14]  # episodes x cycles
    assert all(r.reference_success for r in results)  # the oracle inserts undisturbed from every start
    # the recorded episode comes with its undisturbed reference: the same start, no push
    assert references[0] is not None and not references[0].disturbance_active.any() and all(ref is None for ref in references[1:])
    np.testing.assert_allclose(references[0].ee_pose[0], recordings[0].ee_pose[0])
    forces = [r.disturbance_n for r in results]
    assert all(0.0 <= f <= 30.0 for f in forces) and len(set(forces)) == 4
    assert forces == [disturbance_magnitude(30.0, s) for s in (11, 12, 13, 14)]  # from the seed alone
    for r in results:
        assert r.success and r.first_success_step == r.episode_length < 400  # it ended at the insertion
        assert r.ee_offset_mm > 0.0  # the push moved the end-effector off the undisturbed path
    assert recordings[0] is not None and recordings[0].disturbance_active.any() and all(rec is None for rec in recordings[1:])
    rows = summarize(results, "disturbance_recovery")
    assert rows[0]["episodes"] == 4 and rows[0]["success_rate"] == 1.0


def test_fast_policy_gives_sb3s_deterministic_actions(model_and_env):
    from worker.training.policy import FastPolicy

    model, env = model_and_env
    fast = FastPolicy(model)
    assert fast.fast
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for i in range(50):
        expected, _ = model.predict(obs, deterministic=True)
        got, _ = fast.predict(obs, deterministic=True)
        np.testing.assert_allclose(got, expected, atol=1e-6)
        obs, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
    # stochastic actions are SB3's own
    a, _ = fast.predict(obs, deterministic=False)
    assert a.shape == env.action_space.shape


def test_the_push_offset_counts_the_push_window_and_its_margin_only():
    from worker.training.evaluation import OFFSET_MARGIN_STEPS, push_offset_mm

    reference = np.zeros((200, 3))
    path = reference.copy()
    path[5] = [1.0, 0.0, 0.0]  # before the push (frame 10 is the state after step 10, when it starts)
    path[40 + OFFSET_MARGIN_STEPS + 1:] = [0.0, 2.0, 0.0]  # long after it: what the policy did since
    assert push_offset_mm(path, reference) == 0.0
    path[25] = [0.0, 0.0, 0.012]  # during the push
    assert push_offset_mm(path, reference) == pytest.approx(12.0)
    path[40 + OFFSET_MARGIN_STEPS] = [0.0, 0.03, 0.0]  # the margin's last frame
    assert push_offset_mm(path, reference) == pytest.approx(30.0)
    assert push_offset_mm(path[:8], reference) == 0.0  # ended (inserted) before the push began


def test_the_evaluated_model_is_the_loaded_one_even_when_the_running_run_has_saved_a_newer_checkpoint(tmp_path):
    import json

    from jobs.artifacts import counters_key
    from storage.artifacts import LocalArtifactStore
    from worker.child import evaluated_model

    store = LocalArtifactStore(tmp_path)
    best = run_artifact_key(4, "best")
    store.put_bytes(best, b"the model")
    store.put_bytes(counters_key(4, "best"), json.dumps({"epoch": 65, "env_steps": 130_000}).encode())
    # the worker loaded the 130k best model; then the run saved a better one at 150k
    loaded = evaluated_model(store, 4, "best", best, {}, 130_000)
    store.put_bytes(counters_key(4, "best"), json.dumps({"epoch": 75, "env_steps": 150_000}).encode())
    assert loaded == {"asked": "best", "used": "best", "epoch": 65, "env_steps": 130_000, "untrained": False}
    # read after the newer counters were written (or between the model's and the counters' replacement): the
    # loaded model's own count, and no epoch rather than the newer checkpoint's
    late = evaluated_model(store, 4, "best", best, {}, 130_000, counter_reads=2, wait_s=0.0)
    assert late["env_steps"] == 130_000 and late["epoch"] is None
    final = run_artifact_key(4, "final")
    assert evaluated_model(store, 4, "final", final, {"env_steps": 150_000, "epochs": 75, "best_success_rate": 1.0},
                           150_000)["epoch"] == 75
