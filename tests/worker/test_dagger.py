"""DAgger rounds (``dagger_rounds``): the oracle labels the states the cloned policy visits, the clone reads the
labels, a resumed run keeps them (real SB3, real env, smoke sizes)."""

import numpy as np
import pytest
import torch as th
from pydantic import ValidationError

from envs.oracle import InsertionOracle
from jobs.artifacts import RunLayout
from jobs.config import TrainConfig
from jobs.seeds import DEMO_SEED_OFFSET, SEED_STRIDE
from worker.training.demonstrations import STATE_ONLY_ORACLE, LabelledStates, add_oracle_demonstrations, label_rollouts
from worker.training.policy import FastPolicy
from worker.training.sinks import read_points
from worker.training.train import build_model, make_demo_buffer, make_env, train

SMOKE = dict(action_space="cartesian_impedance", clearance_mm=2.0, seed=3, preset="smoke")
RECIPE = dict(demonstrations=1, demo_batch_share=0.5, bc_pretrain_steps=5)


def _model(**overrides):
    config = TrainConfig(**SMOKE, **{**RECIPE, **overrides})
    preset = config.resolved_preset()
    env = make_env(config, preset)
    model = build_model(config, preset, env, "cpu")
    demo = make_demo_buffer(model, config, preset)
    model.attach_demonstrations(demo)
    add_oracle_demonstrations(model, env, config.demonstrations, seed=config.seed, buffer=demo, **STATE_ONLY_ORACLE)
    return model, env, config


def test_a_round_labels_each_state_the_policy_visited_with_the_oracles_action_there():
    model, env, config = _model()
    try:
        labels = LabelledStates.empty(model.observation_space, env.action_space.shape[0])
        stats = label_rollouts(model, env, episodes=1, seed=config.seed, first_index=7, labels=labels)
        assert len(labels) == stats.env_steps == 30  # the smoke preset's episode, every state once
        # Replay the episode: the policy's own actions drive it (not the labels), and the oracle at each state
        # gives the stored label.
        policy = FastPolicy(model)
        obs, _ = env.reset(seed=DEMO_SEED_OFFSET + SEED_STRIDE * config.seed + 7)
        oracle = InsertionOracle(env, **STATE_ONLY_ORACLE)
        oracle.reset()
        executed = []
        for i in range(30):
            np.testing.assert_allclose(labels.observations["observation"][i], obs["observation"], atol=1e-6)
            np.testing.assert_allclose(labels.actions[i], oracle.act(), atol=1e-6)
            action = policy.predict(obs)[0]
            executed.append(action)
            obs, *_ = env.step(action)
        # an untrained clone is not the oracle: the labels are not the executed actions
        assert np.max(np.abs(np.array(executed) - labels.actions)) > 0.1
    finally:
        env.close()


def test_the_clone_reads_the_labels_beside_the_demonstrations():
    model, env, config = _model()
    try:
        labels = LabelledStates.empty(model.observation_space, env.action_space.shape[0])
        label_rollouts(model, env, episodes=3, seed=config.seed, first_index=1, labels=labels)  # 90 states, 3x the demos'
        labels.actions[:] = 0.9  # a label no demonstration has
        obs = {k: th.as_tensor(v) for k, v in labels.observations.items()}

        def mean_action():
            with th.no_grad():
                return float(model.actor(obs, deterministic=True).mean())

        model.pretrain_bc(300, 32)
        without = mean_action()
        model.attach_labels(labels)
        model.pretrain_bc(300, 32)
        with_labels = mean_action()
        assert with_labels > 0.6 and with_labels > without + 0.4
        # and in the online cloning term: the labelled rows come on top of the batch's demonstration rows
        assert model._label_rows(16, of_total=False) == round(16 * 90 / model.demo_buffer.size())
        data = model.demo_buffer.sample(16)
        logs = {k: [] for k in ("q_filter_accept", "q_demo", "q_pi_demo", "bc_loss", "policy_log_std")}
        model.q_filter = False
        model._bc_term(data, 16, logs)
        model.attach_labels(None)
        model._bc_term(data, 16, logs)
        assert logs["q_demo"][0] != logs["q_demo"][1]  # the means over the cloned rows: labels included, then not
    finally:
        env.close()


def test_a_dagger_run_reports_its_rounds_and_a_resume_keeps_its_labels(tmp_path):
    config = TrainConfig(**SMOKE, **RECIPE, bc_weight=1.0, dagger_rounds=2, dagger_episodes=2, total_timesteps=200)
    calls = {"n": 0}

    def stop_after_100():
        calls["n"] += 1
        return calls["n"] >= 100

    first = train(config, tmp_path / "run", stop_requested=stop_after_100)
    assert first.stopped
    saved = LabelledStates.load(RunLayout(tmp_path / "run").latest / RunLayout.LABELLED_STATES)
    assert len(saved) == 2 * 2 * 30
    second = train(config, tmp_path / "run", resume=True)
    assert not second.stopped and second.env_steps == 200
    points = {p.name: p.value for p in read_points(tmp_path / "run" / "metrics.jsonl") if p.name.startswith("train/dagger")}
    assert points["train/dagger_env_steps"] == 120 and points["train/dagger_labelled_states"] == 120
    again = LabelledStates.load(RunLayout(tmp_path / "run").latest / RunLayout.LABELLED_STATES)
    np.testing.assert_array_equal(again.actions, saved.actions)  # the resume read them, it did not label anew


@pytest.mark.parametrize("overrides, message", [
    (dict(demonstrations=1, demo_batch_share=0.5, dagger_rounds=1), "dagger_rounds=1 needs bc_pretrain_steps > 0"),
    (dict(demonstrations=2, demo_batch_share=0.5, bc_pretrain_steps=5, dagger_rounds=-1), "dagger_rounds"),
    (dict(demonstrations=2, demo_batch_share=0.5, bc_pretrain_steps=5, dagger_rounds=1, dagger_episodes=0), "dagger_episodes"),
    (dict(dagger_rounds=1, bc_pretrain_steps=5), "bc_pretrain_steps=5 needs demonstrations"),
    (dict(demonstrations=100, demo_batch_share=0.5, bc_pretrain_steps=5, dagger_rounds=20, dagger_episodes=50),
     "demonstrations=100 and dagger_rounds=20 x dagger_episodes=50 are 1100 episodes from the run's demonstration starts: at most 1000"),
])
def test_bad_dagger_options_name_the_field_the_value_and_what_is_allowed(overrides, message):
    with pytest.raises(ValidationError) as err:
        TrainConfig(**{**SMOKE, "preset": "demos"}, **overrides)
    assert message in str(err.value)


def test_a_stop_asked_while_the_oracles_episodes_are_made_ends_the_run_before_learning(tmp_path):
    config = TrainConfig(**SMOKE, **RECIPE, dagger_rounds=1, dagger_episodes=3, total_timesteps=100)
    asked = {"n": 0}

    def stop_at_the_second_dagger_episode():  # asked before each oracle episode: 1 demonstration, then DAgger's
        asked["n"] += 1
        return asked["n"] >= 3

    result = train(config, tmp_path / "run", stop_requested=stop_at_the_second_dagger_episode)
    assert result.stopped and result.env_steps == 0 and asked["n"] == 3  # not after the round, not after learning
    assert not RunLayout(tmp_path / "run").latest.exists()  # nothing learned, nothing checkpointed
    again = train(config, tmp_path / "run", resume=True)  # the requeued run starts from scratch
    assert not again.stopped and again.env_steps == 100
    points = [p for p in read_points(tmp_path / "run" / "metrics.jsonl") if p.name == "train/demonstration_successes"]
    assert len(points) == 1
