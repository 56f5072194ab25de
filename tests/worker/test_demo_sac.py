"""The demonstration recipe's options, each against the behaviour it promises (real SB3, real env, smoke sizes)."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch as th
from pydantic import ValidationError
from torch import nn

from jobs.config import TrainConfig
from worker.training.demo_sac import DemoSAC, NormalizingExtractor
from jobs.artifacts import RunLayout
from worker.training.demonstrations import DemoTrajectory, add_oracle_demonstrations, load_trajectories, save_trajectories
from worker.training.policy import FastPolicy
from worker.training.sinks import read_points
from worker.training.train import build_model, make_demo_buffer, make_env, train

SMOKE = dict(action_space="cartesian_impedance", clearance_mm=2.0, seed=0, preset="smoke")
ALL_ON = dict(demonstrations=2, demo_batch_share=0.5, bc_weight=1.0, bc_pretrain_steps=5, demo_starts=0.5,
              critic_layer_norm=True, normalize_observations=True)
DEMO_ACTION = 0.777  # marks the demonstration rows of the buffers below


def _model_with_buffers(overrides: dict, demo_episodes: int = 1):
    config = TrainConfig(**SMOKE, **overrides)
    preset = config.resolved_preset()
    env = make_env(config, preset)
    model = build_model(config, preset, env, "cpu")
    demo = make_demo_buffer(model, config, preset)
    model.attach_demonstrations(demo)
    add_oracle_demonstrations(model, env, demo_episodes, seed=0, buffer=demo)
    demo.actions[: demo.pos] = DEMO_ACTION
    # the policy's own buffer: one episode of random actions (never DEMO_ACTION)
    obs, _ = env.reset(seed=1)
    done = False
    while not done:
        action = np.clip(env.action_space.sample(), -0.5, 0.5)
        next_obs, reward, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        model.replay_buffer.add({k: v[None] for k, v in obs.items()}, {k: v[None] for k, v in next_obs.items()},
                                action[None], np.array([reward]), np.array([done]),
                                [{**info, "TimeLimit.truncated": bool(truncated)}])
        obs = next_obs
    return model, env


def test_every_batch_holds_the_demonstrations_share():
    model, env = _model_with_buffers(dict(demonstrations=1, demo_batch_share=0.25))
    try:
        for _ in range(5):
            batch, n_demo = model.sample_batch(64)
            from_demo = (batch.actions == DEMO_ACTION).all(dim=1)
            assert n_demo == 16 and int(from_demo.sum()) == 16 and bool(from_demo[:16].all())
            assert batch.observations["observation"].shape[0] == 64
    finally:
        env.close()


class _FixedCritic(nn.Module):
    """Q(s, a) = sign * |a|^2: with sign -1 the critic prefers actions near 0 (the policy's), with +1 the demos'."""

    def __init__(self, sign: float):
        super().__init__()
        self.sign = sign

    def forward(self, obs, actions):
        q = self.sign * (actions**2).sum(dim=1, keepdim=True)
        return q, q


@pytest.mark.parametrize("sign, accepted", [(-1.0, False), (1.0, True)])
def test_the_bc_gradient_is_zero_where_the_q_filter_rejects(sign, accepted):
    model, env = _model_with_buffers(dict(demonstrations=1, demo_batch_share=0.5, bc_weight=1.0))
    try:
        batch, n_demo = model.sample_batch(32)
        model.critic = _FixedCritic(sign)  # a stand-in critic: only the filter's decision is under test
        logs = {"q_filter_accept": [], "q_demo": [], "q_pi_demo": [], "bc_loss": [], "policy_log_std": []}
        model.actor.optimizer.zero_grad()
        model._bc_term(batch, n_demo, logs).backward()
        grad = sum(float(p.grad.abs().sum()) for p in model.actor.parameters() if p.grad is not None)
        # the untrained actor's deterministic actions are near 0, the marked demo actions 0.777 in every component
        assert logs["q_filter_accept"] == [1.0 if accepted else 0.0]
        assert (grad > 0) == accepted
    finally:
        env.close()


def test_a_frozen_actor_keeps_its_weights_and_entropy_while_the_critics_learn():
    """``actor_freeze_steps``: the run's first gradient steps move the critics only (the actor's weights and input
    statistics and the entropy coefficient stay); the step after them moves the actor and the entropy again."""
    from stable_baselines3.common.logger import Logger

    model, env = _model_with_buffers(dict(demonstrations=1, demo_batch_share=0.5, init_from_run=1, actor_freeze_steps=3,
                                          normalize_observations=True))
    model.set_logger(Logger(folder=None, output_formats=[]))

    def weights():  # the actor's parameters and buffers (its standardisation's statistics)
        return ([t.detach().clone() for t in [*model.actor.parameters(), *model.actor.buffers()]],
                [p.detach().clone() for p in model.critic.parameters()], model.log_ent_coef.detach().clone())

    def moved(before, after):
        return any(not th.equal(b, a) for b, a in zip(before, after))

    try:
        actor, critic, ent = weights()
        model.train(gradient_steps=3, batch_size=32)
        actor2, critic2, ent2 = weights()
        assert not moved(actor, actor2) and th.equal(ent, ent2) and moved(critic, critic2)
        assert model.demo_stats["actor_frozen"] == 1.0 and model.gradient_steps_done == 3
        assert model.last_policy_entropy is None  # no sampled actions while frozen
        model.train(gradient_steps=1, batch_size=32)
        actor3, _, ent3 = weights()
        assert moved(actor2, actor3) and not th.equal(ent2, ent3)
        assert model.demo_stats["actor_frozen"] == 0.0
        assert np.isfinite(model.last_policy_entropy)
    finally:
        env.close()


class _FarCritic(nn.Module):
    """Q(s, a) = |a|^2: the critic prefers saturated actions, far from an untrained actor's (near 0)."""

    def forward(self, obs, actions):
        q = (actions**2).sum(dim=1, keepdim=True)
        return q, q


def _gap_after_actor_steps(anchor_weight: float, steps: int = 30) -> tuple[float, float]:
    """The action gap to the source before and after ``steps`` actor steps against ``_FarCritic``."""
    from collections import defaultdict

    model, env = _model_with_buffers(dict(demonstrations=1, demo_batch_share=0.5, init_from_run=1,
                                          anchor_weight=anchor_weight))
    try:
        model.attach_source(model.actor)
        model.critic = _FarCritic()  # a stand-in critic: only the actor's terms are under test
        gaps: list[float] = []
        logs = defaultdict(list)
        for _ in range(steps):
            data, n_demo = model.sample_batch(32)
            actions_pi, log_prob = model.actor.action_log_prob(data.observations)
            model._actor_step(data, n_demo, actions_pi, log_prob.reshape(-1, 1), th.tensor(0.0), logs, gaps)
        assert len(gaps) == steps and (len(logs["anchor_loss"]) == steps) == (anchor_weight > 0)
        return gaps[0], gaps[-1]
    finally:
        env.close()


def test_the_anchor_holds_a_fine_tunes_actor_near_its_source_policy():
    """``anchor_weight``: the same actor steps against a critic that pulls the actions away from the source's move
    them far without the anchor and stay near the source with it; the gap is measured either way."""
    first_free, free = _gap_after_actor_steps(0.0)
    first_held, held = _gap_after_actor_steps(100.0)
    assert first_free == first_held == 0.0  # the first step starts at the source
    assert free > 0.05 and held < free / 10, (free, held)


def test_the_anchor_needs_its_source_actor():
    model, env = _model_with_buffers(dict(demonstrations=1, demo_batch_share=0.5, init_from_run=1, anchor_weight=1.0))
    try:
        with pytest.raises(ValueError, match="anchor_weight=1 needs the source policy's actor"):
            model.train(gradient_steps=1, batch_size=32)
    finally:
        env.close()


def test_an_anchored_fine_tune_measures_its_gap_resumes_with_its_source_and_saves_a_plain_zip(tmp_path, monkeypatch):
    """Through ``train``: a fine-tune's source actor is attached before the first step (the anchor and the
    per-episode ``train/source_action_gap``), attached again from the source's file on resume (it is not in the
    checkpoint), and the saved zip holds no source (plain ``SAC.load`` predicts with it)."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.save_util import load_from_zip_file

    options = dict(demonstrations=2, demo_batch_share=0.5, normalize_observations=True)
    source = train(TrainConfig(**SMOKE, **options, total_timesteps=100), tmp_path / "source")
    config = TrainConfig(**SMOKE, **options, total_timesteps=200, init_from_run=1, anchor_weight=1.0)
    attached = []
    attach = DemoSAC.attach_source
    def record(self, actor):
        attach(self, actor)
        attached.append({k: v.clone() for k, v in self.source_actor.state_dict().items()})  # what the run holds

    monkeypatch.setattr(DemoSAC, "attach_source", record)
    calls = {"n": 0}

    def stop_after_100():
        calls["n"] += 1
        return calls["n"] >= 100

    assert train(config, tmp_path / "run", stop_requested=stop_after_100, init_model=source.model_path).stopped
    result = train(config, tmp_path / "run", resume=True, init_model=source.model_path)
    assert result.env_steps == 200 and len(attached) == 2
    reference = SAC.load(source.model_path, device="cpu").actor.state_dict()
    for held in attached:  # both times the source's actor, its input statistics included
        assert held.keys() == reference.keys() and all(th.equal(held[k], v) for k, v in reference.items())
    points = read_points(tmp_path / "run" / "metrics.jsonl")
    gaps = [p for p in points if p.name == "train/source_action_gap"]
    assert gaps and all(np.isfinite(p.value) and p.value >= 0 for p in gaps)
    assert max(p.value for p in gaps) > 0  # the actor moved: the gap is measured, not a constant
    data, _, _ = load_from_zip_file(result.model_path)
    assert "source_actor" not in data and "last_source_action_gap" not in data
    env = make_env(config, config.resolved_preset())
    obs, _ = env.reset(seed=3)
    assert SAC.load(result.model_path, device="cpu").predict(obs, deterministic=True)[0].shape == env.action_space.shape
    env.close()


def test_bc_pretraining_moves_the_actor_onto_the_demonstrations():
    model, env = _model_with_buffers(dict(demonstrations=1, demo_batch_share=0.5, bc_pretrain_steps=1))
    try:
        obs = {k: th.as_tensor(v[:30, 0]) for k, v in model.demo_buffer.observations.items()}

        def error():
            with th.no_grad():
                return float(((model.actor(obs, deterministic=True) - DEMO_ACTION) ** 2).mean())

        before = error()
        model.pretrain_bc(200, 32)
        after = error()
        assert after < 0.1 * before
    finally:
        env.close()


@pytest.mark.parametrize("on_samples", [False, True])
def test_cloning_the_sampled_action_narrows_the_noise_and_cloning_the_mean_does_not(on_samples):
    model, env = _model_with_buffers(dict(demonstrations=1, demo_batch_share=0.5, bc_pretrain_steps=1,
                                          bc_on_samples=on_samples))
    try:
        obs = {k: th.as_tensor(v[:30, 0]) for k, v in model.demo_buffer.observations.items()}

        def log_std():
            with th.no_grad():
                return float(model.actor.get_action_dist_params(obs)[1].mean())

        before = log_std()
        model.pretrain_bc(200, 32)
        # the mean reaches the demonstrations either way; only the sampled action's error reaches the noise's scale
        with th.no_grad():
            assert float(((model.actor(obs, deterministic=True) - DEMO_ACTION) ** 2).mean()) < 0.05
        # (the mean's cloning moves the noise only through the layers the two heads share, up or down a little)
        assert (log_std() < before - 0.5) == on_samples
    finally:
        env.close()


def test_the_critics_hold_layer_norm_and_the_plain_recipe_does_not():
    for layer_norm in (True, False):
        config = TrainConfig(**SMOKE, critic_layer_norm=layer_norm)
        env = make_env(config, config.resolved_preset())
        model = build_model(config, config.resolved_preset(), env, "cpu")
        for critic in (model.critic, model.critic_target):
            norms = [m for q in critic.q_networks for m in q if isinstance(m, nn.LayerNorm)]
            assert len(norms) == (2 * 2 if layer_norm else 0)  # 2 critics x 2 hidden layers (smoke: 16 x 16)
            # the registered submodules are the ones forward uses
            assert all(getattr(critic, f"qf{i}") is q for i, q in enumerate(critic.q_networks))
        env.close()


def test_standardisation_statistics_follow_the_batches():
    space = make_env(TrainConfig(**SMOKE), TrainConfig(**SMOKE).resolved_preset()).observation_space
    ext = NormalizingExtractor(space)
    rng = np.random.default_rng(0)
    batches = [{k: th.as_tensor(rng.normal(3.0, 2.0, size=(100, *s.shape)).astype(np.float32)) for k, s in space.spaces.items()}
               for _ in range(3)]
    for b in batches:
        ext.update(b)
    flat = th.cat([ext.flatten(b) for b in batches])
    assert th.allclose(ext.obs_mean, flat.mean(0), atol=1e-4)
    assert th.allclose(ext.obs_var, flat.var(0, unbiased=False), atol=1e-3)
    assert float(ext.obs_count) == 300


def test_a_run_with_every_option_saves_a_zip_that_alone_predicts_what_the_trained_policy_did(tmp_path):
    config = TrainConfig(**SMOKE, **ALL_ON, total_timesteps=200)
    result = train(config, tmp_path / "run")
    points = read_points(tmp_path / "run" / "metrics.jsonl")
    names = {p.name for p in points}
    assert {"train/bc_loss", "train/q_filter_accept", "train/q_demo", "train/q_pi_demo", "train/bc_pretrain_loss",
            "train/demo_start_k", "train/demonstration_successes"} <= names
    # the policy's entropy per training episode once the gradient steps have begun (not only at evaluations)
    episodes = [p.env_steps for p in points if p.name == "train/episode_success"]
    entropy = [p.env_steps for p in points if p.name == "train/policy_entropy"]
    assert entropy and entropy == episodes[len(episodes) - len(entropy):]
    # the zip, in a fresh interpreter: plain SAC.load, and the actions of fixed observations
    env = make_env(config, config.resolved_preset())
    observations = [{k: v.astype(np.float32) for k, v in env.observation_space.sample().items()} for _ in range(5)]
    obs, _ = env.reset(seed=7)
    observations.append(obs)
    np.savez(tmp_path / "obs.npz", **{f"{i}.{k}": v for i, o in enumerate(observations) for k, v in o.items()})
    script = textwrap.dedent(
        f"""
        import numpy as np
        from stable_baselines3 import SAC
        model = SAC.load({str(result.model_path)!r}, device="cpu")
        ext = model.policy.actor.features_extractor
        assert type(ext).__name__ == "NormalizingExtractor" and float(ext.obs_count) > 0
        data = np.load({str(tmp_path / "obs.npz")!r})
        out = []
        for i in range({len(observations)}):
            obs = {{k: data[f"{{i}}.{{k}}"] for k in ("observation", "achieved_goal", "desired_goal")}}
            out.append(model.predict(obs, deterministic=True)[0])
        np.save({str(tmp_path / "actions.npy")!r}, np.array(out))
        """
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert done.returncode == 0, done.stderr
    loaded_actions = np.load(tmp_path / "actions.npy")
    # the trained policy in this process: the checkpoint's model (the same weights and statistics as the zip)
    trained = DemoSAC.load(tmp_path / "run" / "checkpoints" / "latest" / "model.zip", env=env, device="cpu")
    stats = trained.policy.actor.features_extractor
    assert float(stats.obs_var.min()) != 1.0 or float(stats.obs_mean.abs().max()) > 0  # trained statistics, not the defaults
    fast = FastPolicy(trained)
    assert fast.fast and fast.normalize is not None
    for i, o in enumerate(observations):
        expected = trained.predict(o, deterministic=True)[0]
        np.testing.assert_allclose(loaded_actions[i], expected, atol=1e-6)
        np.testing.assert_allclose(fast.predict(o)[0], expected, atol=1e-5)
    env.close()


def _stopped_demonstration_run(tmp_path, config):
    calls = {"n": 0}

    def stop_after_100():
        calls["n"] += 1
        return calls["n"] >= 100

    first = train(config, tmp_path / "run", stop_requested=stop_after_100)
    assert first.stopped
    return RunLayout(tmp_path / "run").latest


def test_resume_of_a_demonstration_run_reads_its_demonstrations_from_the_checkpoint_and_continues(tmp_path, monkeypatch):
    import worker.training.train as training

    config = TrainConfig(**SMOKE, **ALL_ON, total_timesteps=200)
    latest = _stopped_demonstration_run(tmp_path, config)
    saved_rows = np.load(latest / RunLayout.DEMO_BUFFER)["observations.observation"]
    saved_states = load_trajectories(latest / RunLayout.DEMO_TRAJECTORIES)
    assert len(saved_rows) == 2 * 30 and saved_states == ()  # smoke episodes never insert: no states to start from

    def no_oracle(*args, **kwargs):
        raise AssertionError("the resume made the demonstrations again")

    monkeypatch.setattr(training, "add_oracle_demonstrations", no_oracle)
    seen = {}
    attach = DemoSAC.attach_demonstrations
    monkeypatch.setattr(DemoSAC, "attach_demonstrations", lambda self, buffer: (seen.setdefault("buffer", buffer), attach(self, buffer)))
    second = train(config, tmp_path / "run", resume=True)
    assert not second.stopped and second.env_steps == 200
    # the demonstrations' own buffer is the checkpoint's, row for row
    np.testing.assert_array_equal(seen["buffer"].observations["observation"][: len(saved_rows), 0], saved_rows[:, 0])
    assert seen["buffer"].pos == len(saved_rows)
    steps = [p.env_steps for p in read_points(tmp_path / "run" / "metrics.jsonl") if p.name == "train/episode_length"]
    assert len(steps) == len(set(steps))  # no episode counted twice
    demo_points = [p for p in read_points(tmp_path / "run" / "metrics.jsonl") if p.name == "train/demonstration_successes"]
    assert len(demo_points) == 1  # reported once, at env step 0


def test_demonstration_states_round_trip_through_their_checkpoint_file(tmp_path):
    rng = np.random.default_rng(0)
    states = tuple(DemoTrajectory(rng.normal(size=(n, 2, 7)), rng.normal(size=(n, 2, 7)), n - 3) for n in (5, 9, 4))
    save_trajectories(states, tmp_path / "t.npz")
    back = load_trajectories(tmp_path / "t.npz")
    assert [(len(t.q), t.first_success_step) for t in back] == [(5, 2), (9, 6), (4, 1)]
    for a, b in zip(states, back):
        np.testing.assert_array_equal(a.q, b.q)
        np.testing.assert_array_equal(a.qd, b.qd)


def test_resume_from_a_checkpoint_without_the_demonstrations_makes_them_again(tmp_path, monkeypatch):
    """A checkpoint written before it held them (or without the files): the same seeded oracle episodes again."""
    import worker.training.train as training

    config = TrainConfig(**SMOKE, **ALL_ON, total_timesteps=200)
    latest = _stopped_demonstration_run(tmp_path, config)
    (latest / RunLayout.DEMO_BUFFER).unlink()
    (latest / RunLayout.DEMO_TRAJECTORIES).unlink()
    made = []
    real = training.add_oracle_demonstrations
    monkeypatch.setattr(training, "add_oracle_demonstrations", lambda *a, **k: made.append(1) or real(*a, **k))
    assert train(config, tmp_path / "run", resume=True).env_steps == 200
    assert made == [1]


@pytest.mark.parametrize("overrides, field", [
    (dict(demonstrations=2, demo_batch_share=0.95), "demo_batch_share"),
    (dict(demonstrations=2, demo_batch_share=-0.1), "demo_batch_share"),
    (dict(demo_batch_share=0.5), "demo_batch_share=0.5 needs demonstrations"),
    (dict(bc_weight=1.0), "bc_weight=1.0 needs demonstrations"),
    (dict(demo_starts=0.5), "demo_starts=0.5 needs demonstrations"),
    (dict(demonstrations=2, bc_weight=1.0), "bc_weight=1.0 needs demo_batch_share"),
    (dict(demonstrations=2, bc_pretrain_steps=10), "bc_pretrain_steps=10 needs demo_batch_share"),
    (dict(demonstrations=2, demo_starts=1.5), "demo_starts"),
    (dict(demonstrations=2, bc_weight=-1.0, demo_batch_share=0.5), "bc_weight"),
    (dict(demonstrations=2, demo_batch_share=0.5, bc_on_samples=True), "bc_on_samples=True needs bc_weight > 0 or bc_pretrain_steps > 0"),
    (dict(demonstrations=200), "demonstrations=200 of up to 30 steps (6000 transitions) do not fit the replay buffer of 5000"),
    (dict(demonstrations=2, demo_batch_share=0.5, actor_freeze_steps=5), "actor_freeze_steps=5 needs init_from_run"),
    (dict(init_from_run=1, actor_freeze_steps=5), "actor_freeze_steps=5 needs the demonstration-aware SAC"),
    (dict(init_from_run=1, demonstrations=2, demo_batch_share=0.5, actor_freeze_steps=-1), "actor_freeze_steps"),
    (dict(demonstrations=2, demo_batch_share=0.5, anchor_weight=2.0), "anchor_weight=2 needs init_from_run"),
    (dict(init_from_run=1, anchor_weight=2.0), "anchor_weight=2 needs the demonstration-aware SAC"),
    (dict(init_from_run=1, demonstrations=2, demo_batch_share=0.5, anchor_weight=-1.0), "anchor_weight"),
])
def test_bad_recipe_options_name_the_field_the_value_and_what_is_allowed(overrides, field):
    with pytest.raises(ValidationError) as err:
        TrainConfig(**SMOKE, **overrides)
    assert field in str(err.value)


def test_the_joint_residual_actor_outputs_the_holding_target_plus_a_change_at_the_delta_scale():
    config = TrainConfig(**{**SMOKE, "action_space": "joint_position"}, joint_residual=True)
    env = make_env(config, config.resolved_preset())
    model = build_model(config, config.resolved_preset(), env, "cpu")
    obs, _ = env.reset(seed=4)
    u = env.unwrapped
    q = np.concatenate([s.q for s in u._states])
    hold = np.concatenate([(s.q - c.q_home) / c.target_band_rad for s, c in zip(u._states, u.controllers)])
    mu = model.actor.mu
    with th.no_grad():
        mu.weight.zero_()
        mu.bias.zero_()
    np.testing.assert_allclose(model.predict(obs, deterministic=True)[0], hold, atol=1e-5)
    with th.no_grad():
        mu.bias.fill_(1.0)  # one unit of the network's output: +0.05 rad on every joint (tanh's slope near 0 aside)
    q_target = np.concatenate([c.q_home for c in u.controllers]) + model.predict(obs, deterministic=True)[0]
    np.testing.assert_allclose(q_target - q, 0.05 * (1 - hold**2), atol=2e-3)
    assert not FastPolicy(model).fast  # FastPolicy does not reproduce this actor: predict is used
    env.close()
    with pytest.raises(ValidationError, match="joint_residual=True needs joint_target 'absolute' \\(got 'delta'\\)"):
        TrainConfig(**{**SMOKE, "action_space": "joint_position"}, joint_target="delta", joint_residual=True)
    cartesian = TrainConfig(**SMOKE, joint_residual=True)  # ignored by the Cartesian spaces, as joint_target is
    assert not cartesian.uses_demo_sac()
