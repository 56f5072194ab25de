"""Training end to end on the smoke preset: real SB3 SAC + HER on the real env."""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import torch
import pytest
from pydantic import ValidationError

from jobs.config import TrainConfig, load_preset
from worker.training import replay_buffer
from worker.training.callbacks import Counters
from jobs.config import load_preset_file
from jobs.vocabulary import PRESET_NAMES
from worker.training.sinks import ListSink, read_points
from worker.training.train import build_model, make_env, train

SMOKE = dict(action_space="cartesian_impedance", clearance_mm=2.0, seed=0, preset="smoke")


def test_the_best_model_is_saved_only_by_an_evaluation_that_inserted_and_beat_the_last_best():
    from types import SimpleNamespace

    from worker.training.callbacks import EvalOutcome, PeriodicEvaluation, RunState

    rates = iter([0.0, 0.0, 0.4, 0.3, 0.4, 0.6])
    saved = []

    def evaluate(model):
        r = next(rates)
        return EvalOutcome(success_rate=r, mean_episode_length=1.0, physical_success_rate=r, max_penetration_mm=0.0)

    state = RunState(ListSink(), Counters())
    hooks = PeriodicEvaluation(state, every_epochs=1, evaluate=evaluate,
                               save_checkpoint=lambda m, c, best: saved.append((c.epoch, c.best_success_rate, best)))
    hooks.model = SimpleNamespace(num_timesteps=0, gradient_steps_done=0,
                                  actor=SimpleNamespace(optimizer=SimpleNamespace(param_groups=[{"lr": 1e-3}])))
    for epoch in range(6):
        state.counters.epoch = epoch
        hooks.run()
    # epochs 0 and 1 inserted nothing: no best; then 0.4 (epoch 2), not 0.3 or 0.4 again, then 0.6
    assert saved == [(2, 0.4, True), (5, 0.6, True)]


def test_episode_metrics_count_the_episodes_of_every_env_of_a_vec_env():
    from types import SimpleNamespace

    from worker.training.callbacks import EpisodeMetrics, RunState

    sink, progress = ListSink(), []
    state = RunState(sink, Counters())
    cb = EpisodeMetrics(state, total_timesteps=None, total_epochs=3, on_progress=lambda *a: progress.append(a))
    cb.init_callback(SimpleNamespace(num_timesteps=0, gradient_steps_done=0, get_env=lambda: None))
    # two envs: env 1 ends after 2 steps, env 0 after 3, env 1 again after 1 more (the third epoch: the budget)
    steps = [([False, False], [{}, {}]), ([False, True], [{}, {"is_success": True}]),
             ([True, False], [{"is_success": False}, {}]), ([False, True], [{}, {"is_success": False}])]
    going = [cb.update_locals({"dones": dones, "infos": infos}) or cb.on_step() for dones, infos in steps]
    assert going == [True, True, True, False] and state.counters.epoch == 3
    lengths = [p.value for p in sink.points if p.name == "train/episode_length"]
    successes = [p.value for p in sink.points if p.name == "train/episode_success"]
    assert lengths == [2, 3, 2] and successes == [1.0, 0.0, 0.0] and [a[2] for a in progress] == [1, 2, 3]


def test_smoke_run_writes_metrics_checkpoints_and_a_plain_loadable_model(tmp_path):
    result = train(TrainConfig(**SMOKE), tmp_path / "run")
    run = tmp_path / "run"
    assert result.env_steps == 300 and result.epochs == 10 and not result.stopped
    assert result.gradient_steps == 300 - 60  # one per step after learning_starts
    points = read_points(run / "metrics.jsonl")
    names = {p.name for p in points}
    assert {"train/episode_success", "train/episode_length", "eval/success_rate", "eval/mean_episode_length"} <= names
    evals = [p for p in points if p.name == "eval/success_rate"]
    assert [p.epoch for p in evals] == [2, 4, 6, 8, 10]  # every 2nd epoch (the smoke preset)
    assert all(p.env_steps == 30 * p.epoch for p in evals)
    assert all(b.wall_time_s >= a.wall_time_s for a, b in zip(points, points[1:]))
    for name in ("model.zip", "replay_buffer.npz", "counters.json"):
        assert (run / "checkpoints" / "latest" / name).stat().st_size > 0
    from jobs.artifacts import RUN_FILES

    # the layout the training function writes is the one the service reads (jobs.artifacts)
    # (a smoke run never inserts: it has no best model, which only an evaluation that inserted makes)
    assert sorted(k for k, rel in RUN_FILES.items() if not (run / rel).is_file()) == ["best_model"]
    assert Counters.load(run / "checkpoints" / "latest" / "counters.json").env_steps == 300
    assert not (run / "checkpoints" / "best").exists() and result.best_success_rate < 0
    assert json.loads((run / "config.json").read_text())["config"]["action_space"] == "cartesian_impedance"
    # Plain SB3, in a fresh interpreter that never imports this project.
    script = textwrap.dedent(
        f"""
        import sys
        from stable_baselines3 import SAC
        model = SAC.load({str(result.model_path)!r})
        action, _ = model.predict(model.observation_space.sample(), deterministic=True)
        assert action.shape == (12,), action.shape
        assert "envs" not in sys.modules and "worker" not in sys.modules
        print("loaded", model.num_timesteps)
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "loaded 300" in out.stdout


def test_stop_then_resume_continues_counters_and_restores_the_replay_buffer(tmp_path):
    from stable_baselines3 import SAC

    config = TrainConfig(**SMOKE)
    run = tmp_path / "run"
    calls = {"n": 0}

    def stop_after_130_steps():
        calls["n"] += 1
        return calls["n"] >= 130

    first = train(config, run, stop_requested=stop_after_130_steps)
    assert first.stopped and first.model_path is None
    assert first.env_steps == 130
    saved = Counters.load(run / "checkpoints" / "latest" / "counters.json")
    assert saved.env_steps == 130 and saved.epoch == 4

    # The checkpoint's replay buffer holds every stored transition of the first part.
    env = make_env(config, config.resolved_preset())
    model = SAC.load(run / "checkpoints" / "latest" / "model.zip", env=env)
    replay_buffer.load_filled(model.replay_buffer, run / "checkpoints" / "latest" / "replay_buffer.npz")
    with pytest.warns(UserWarning, match="last trajectory in the replay buffer will be truncated"):
        model.replay_buffer.truncate_last_trajectory()  # stopped mid-episode
    assert model.num_timesteps == 130
    assert model.replay_buffer.size() == 129  # the step that saw the stop request is not stored by SB3
    env.close()

    with pytest.raises(ValueError, match="already holds a run"):
        train(config, run)
    second = train(config, run, resume=True)
    assert second.env_steps == 300 and not second.stopped
    assert second.epochs > saved.epoch
    assert second.gradient_steps > first.gradient_steps
    points = read_points(run / "metrics.jsonl")
    keys = [(p.name, p.env_steps) for p in points]
    assert len(keys) == len(set(keys))  # no point twice
    assert max(p.env_steps for p in points if p.name == "eval/success_rate") > 130


def test_learning_rate_final_anneals_over_the_whole_budget_across_a_resume(tmp_path):
    """``learning_rate_final``: the optimisers' rate falls linearly from ``learning_rate`` over the env-step
    budget; a run stopped and resumed goes on from where the schedule was (not from its start), and the
    final zip, schedule and all, loads with plain ``SAC.load``."""
    from stable_baselines3 import SAC

    def lrs(model):
        return {group["lr"] for opt in (model.actor.optimizer, model.critic.optimizer, model.ent_coef_optimizer)
                for group in opt.param_groups}

    config = TrainConfig(**SMOKE, overrides={"learning_rate": 1e-3, "learning_rate_final": 1e-4})
    run = tmp_path / "run"
    calls = {"n": 0}

    def stop_after_150_steps():
        calls["n"] += 1
        return calls["n"] >= 150

    assert train(config, run, stop_requested=stop_after_150_steps).stopped
    env = make_env(config, config.resolved_preset())  # SB3 loads a HER model only with an env
    halfway = SAC.load(run / "checkpoints" / "latest" / "model.zip", env=env)
    (lr,) = lrs(halfway)
    assert lr == pytest.approx(1e-3 - 0.5 * 9e-4, rel=0.02)  # the last gradient phase, at ~150 of 300 env steps
    assert train(config, run, resume=True).env_steps == 300
    final = SAC.load(run / "model.zip", env=env)
    (lr,) = lrs(final)
    assert lr == pytest.approx(1e-4, rel=0.02)  # had the resume restarted the schedule: ~5.5e-4
    assert final.lr_schedule(0.0) == pytest.approx(1e-4)

    constant = SAC.load(train(TrainConfig(**SMOKE, epochs=3), tmp_path / "constant").model_path, env=env)
    assert lrs(constant) == {1e-3}  # the preset's rate, unchanged, without the option
    env.close()


def test_learning_rate_final_at_switches_the_rate_after_the_evaluation_that_reaches_it(tmp_path, monkeypatch):
    """``learning_rate_final_at``: the rate stays ``learning_rate`` (no anneal) until an evaluation's physical
    success reaches it, then is ``learning_rate_final``: logged as ``train/learning_rate``, held by the saved zip
    (plain ``SAC.load``). The smoke preset never inserts, so the evaluations' rates are given here (the one layer
    replaced; training, checkpoints and the zip are real)."""
    from stable_baselines3 import SAC

    from worker.training import train as train_module
    from worker.training.callbacks import EvalOutcome

    rates = iter([0.0, 0.95, 0.0, 0.0, 0.0])  # evaluations at epochs 2, 4, 6, 8 and 10 (the end)
    monkeypatch.setattr(train_module, "evaluate_policy_success", lambda *a: EvalOutcome(
        success_rate=(r := next(rates)), mean_episode_length=30.0, physical_success_rate=r, max_penetration_mm=0.0))
    config = TrainConfig(**SMOKE, overrides={"learning_rate": 1e-3, "learning_rate_final": 1e-4, "learning_rate_final_at": 0.9})
    sink = ListSink()
    result = train(config, tmp_path / "run", sink=sink)
    logged = [p.value for p in sink.points if p.name == "train/learning_rate"]
    # the first evaluation (0.0) leaves it; the second (0.95) switches it from the next gradient phase on, and a
    # worse evaluation after that does not switch it back
    assert logged == [pytest.approx(1e-3), pytest.approx(1e-3), pytest.approx(1e-4), pytest.approx(1e-4), pytest.approx(1e-4)]
    env = make_env(config, config.resolved_preset())
    model = SAC.load(result.model_path, env=env)
    assert [g["lr"] for g in model.actor.optimizer.param_groups] == [pytest.approx(1e-4)]
    assert model.lr_schedule(1.0) == pytest.approx(1e-4)
    env.close()


def test_learning_rate_final_at_is_switched_again_on_a_resume(tmp_path):
    """A resumed run whose checkpointed best evaluation had reached ``learning_rate_final_at`` trains at
    ``learning_rate_final`` (the switch is decided from the checkpoint's counters); below it, at ``learning_rate``."""
    from stable_baselines3 import SAC

    config = TrainConfig(**SMOKE, overrides={"learning_rate": 1e-3, "learning_rate_final": 1e-4, "learning_rate_final_at": 0.5})
    env = make_env(config, config.resolved_preset())
    for best, expected in ((0.4, 1e-3), (0.5, 1e-4)):
        run, calls = tmp_path / f"best{best}", {"n": 0}

        def stop_after_150_steps():
            calls["n"] += 1
            return calls["n"] >= 150

        assert train(config, run, stop_requested=stop_after_150_steps).stopped
        counters_path = run / "checkpoints" / "latest" / "counters.json"
        counters = Counters.load(counters_path)
        assert counters.best_success_rate < 0.5  # the smoke run never inserts: the counters below are this test's
        counters.best_success_rate = best
        counters.save(counters_path)
        final = SAC.load(train(config, run, resume=True).model_path, env=env)
        assert [g["lr"] for g in final.critic.optimizer.param_groups] == [pytest.approx(expected)]
    env.close()


def test_epoch_budget_and_a_custom_sink(tmp_path):
    sink = ListSink()
    result = train(TrainConfig(**SMOKE, epochs=3), tmp_path / "run", sink=sink)
    assert result.epochs == 3 and result.env_steps == 90
    assert [p.epoch for p in sink.points if p.name == "train/episode_length"] == [1, 2, 3]
    assert not (tmp_path / "run" / "metrics.jsonl").exists()


@pytest.mark.parametrize(
    ("changes", "field", "message"),
    [
        ({"clearance_mm": 0}, "clearance_mm", "Input should be greater than 0"),
        ({"clearance_mm": 12}, "clearance_mm", "Input should be less than or equal to 10"),
        ({"initial_offset": -1}, "initial_offset", "Input should be greater than or equal to 0"),
        ({"total_timesteps": 10**10}, "total_timesteps", "less than or equal to 1000000000"),
        ({"action_space": "torque"}, "action_space", "Input should be 'joint_position', 'cartesian_impedance' or 'variable_impedance'"),
        ({"preset": "huge"}, "preset", "Input should be 'paper', 'fast', 'demos', 'recipe' or 'smoke'"),
        ({"seed": -1}, "seed", "greater than or equal to 0"),
        ({"total_timesteps": 10, "epochs": 2}, "", "at most one of total_timesteps or epochs"),
        ({"overrides": {"lr": 0.1}}, "overrides.lr", "Extra inputs are not permitted"),
        ({"overrides": {"batch_size": 0}}, "overrides.batch_size", "greater than or equal to 1"),
        ({"overrides": {"learning_rate": "fast"}}, "overrides.learning_rate", "valid number"),
        ({"overrides": {"learning_rate_final": 0.0}}, "overrides.learning_rate_final", "greater than 0"),
        ({"overrides": {"learning_rate_final": 2.0}}, "overrides.learning_rate_final", "less than or equal to 1"),
        ({"overrides": {"learning_rate_final_at": 0.9}}, "overrides.learning_rate_final_at",
         "learning_rate_final_at=0.9 needs learning_rate_final (the rate it switches to; got None)"),
        ({"overrides": {"learning_rate_final": 1e-4, "learning_rate_final_at": 0.0}}, "overrides.learning_rate_final_at", "greater than 0"),
        ({"overrides": {"learning_rate_final": 1e-4, "learning_rate_final_at": 1.5}}, "overrides.learning_rate_final_at",
         "less than or equal to 1"),
        ({"overrides": {"learning_starts": 10}}, "overrides.learning_starts", "learning_starts must be > max_episode_steps (30) (got 10)"),
        ({"overrides": {"goal_selection_strategy": "random"}}, "overrides.goal_selection_strategy", "'future', 'final' or 'episode'"),
    ],
)
def test_invalid_configs_name_the_field_and_what_is_allowed(changes, field, message):
    with pytest.raises(ValidationError) as err:
        TrainConfig(**{**SMOKE, **changes})
    text = str(err.value)
    assert message in text
    assert field in text


def test_presets_load_and_the_paper_preset_is_the_paper():
    for name in PRESET_NAMES:
        assert load_preset(name).name == name
    p = load_preset("paper")
    assert (p.run, p.run_for) == ({}, [])  # no run options: a paper run is plain SB3 SAC + HER unless it asks
    assert not TrainConfig(**{**SMOKE, "preset": "paper"}).uses_demo_sac()
    s = p.sac
    assert (s.learning_rate, s.batch_size, s.buffer_size, s.learning_starts, s.tau) == (1e-5, 256, 800_000, 10_000, 0.005)
    assert (s.train_freq, s.train_freq_unit, s.gradient_steps) == (1, "episode", 1000)
    assert (s.n_sampled_goal, s.goal_selection_strategy) == (6, "future")
    assert (p.eval.every_epochs, p.eval.episodes, p.env.max_episode_steps) == (5, 10, 400)


def test_paper_networks_have_4_and_3_linear_layers():
    import torch

    config = TrainConfig(**{**SMOKE, "preset": "paper"}, overrides={"buffer_size": 1000, "learning_starts": 401})
    preset = config.resolved_preset()
    env = make_env(config, preset)
    model = build_model(config, preset, env, "cpu")
    q_net = model.critic.q_networks[0]
    linear_q = [m for m in q_net.modules() if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in linear_q] == [256, 256, 256, 1]
    actor = model.actor
    linear_pi = [m for m in actor.latent_pi.modules() if isinstance(m, torch.nn.Linear)] + [actor.mu]
    assert [m.out_features for m in linear_pi] == [256, 256, 12]
    assert all(isinstance(m, torch.nn.ReLU) for m in q_net.modules() if isinstance(m, torch.nn.ReLU | torch.nn.Tanh))
    env.close()


def test_a_preset_file_with_an_unknown_key_is_an_error(tmp_path):
    text = (Path(__file__).parents[2] / "jobs" / "presets" / "smoke.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[sac]", "[sac]\nlearning_rat = 0.1"))
    with pytest.raises(ValueError, match="learning_rat") as err:
        load_preset_file(bad)
    assert "Extra inputs are not permitted" in str(err.value)
    missing = tmp_path / "missing.toml"
    missing.write_text(text.replace("gamma = 0.95\n", ""))
    with pytest.raises(ValueError, match="gamma"):
        load_preset_file(missing)


def test_cli_train_runs_the_smoke_preset_and_rejects_bad_input(tmp_path):
    dualarm = str(Path(sys.executable).with_name("dualarm"))
    env = {"DUALARM_DATA_DIR": str(tmp_path), "PATH": "/usr/bin:/bin"}
    ok = subprocess.run(
        [dualarm, "train", "--action-space", "joint_position", "--clearance-mm", "2", "--seed", "3", "--preset", "smoke", "--no-progress"],
        capture_output=True, text=True, env=env, timeout=300,
    )
    assert ok.returncode == 0, ok.stderr
    assert "eval success" in ok.stdout and "done: 300 env steps" in ok.stdout
    # the folder is the run's name as the service gives it (jobs.config.run_name)
    assert (tmp_path / "runs" / "joint_position-2mm-smoke-seed3" / "model.zip").exists()
    bad = subprocess.run(
        [dualarm, "train", "--action-space", "joint_position", "--clearance-mm", "2", "--seed", "3", "--set", "batch_size=-4"],
        capture_output=True, text=True, env=env, timeout=120,
    )
    assert bad.returncode == 2
    assert "batch_size" in bad.stderr and "greater than or equal to 1" in bad.stderr


def test_resume_through_a_custom_sink_discards_the_points_after_the_checkpoint(tmp_path):
    config = TrainConfig(**SMOKE)
    sink = ListSink()
    steps = {"n": 0}

    def stop_at_75():
        steps["n"] += 1
        return steps["n"] >= 75

    train(config, tmp_path / "run", sink=sink, stop_requested=stop_at_75)
    # A crash after the checkpoint would leave points the checkpoint does not cover: fake one.
    from worker.training.sinks import MetricPoint

    sink.write([MetricPoint("train/episode_length", 30.0, 90, 3, 9.9)])
    train(config, tmp_path / "run", sink=sink, resume=True)
    keys = [(p.name, p.env_steps) for p in sink.points]
    assert len(keys) == len(set(keys))
    assert sink.points[-1].env_steps == 300


def test_resuming_a_finished_run_changes_nothing(tmp_path):
    config = TrainConfig(**SMOKE, epochs=2)
    first = train(config, tmp_path / "run")
    again = train(config, tmp_path / "run", resume=True)
    assert (again.env_steps, again.epochs, again.gradient_steps) == (first.env_steps, first.epochs, first.gradient_steps)
    assert again.model_path.exists()


def test_cli_train_stops_on_sigterm_with_a_checkpoint_and_resumes(tmp_path):
    import signal
    import time

    dualarm = str(Path(sys.executable).with_name("dualarm"))
    env = {"DUALARM_DATA_DIR": str(tmp_path), "PATH": "/usr/bin:/bin"}
    cmd = [dualarm, "train", "--action-space", "cartesian_impedance", "--clearance-mm", "2", "--seed", "0",
           "--preset", "smoke", "--total-timesteps", "3000", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    run = tmp_path / "runs" / "cartesian_impedance-2mm-smoke-seed0"
    deadline = time.monotonic() + 120
    while not (run / "metrics.jsonl").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "stopping at the next step" in out and "--resume" in out
    saved = Counters.load(run / "checkpoints" / "latest" / "counters.json")
    assert 0 < saved.env_steps < 3000
    # A different budget is a different config: refused, with the reason.
    other = subprocess.run(cmd[:-2] + ["4000", "--resume", "--no-progress"], capture_output=True, text=True, env=env, timeout=300)
    assert other.returncode == 2 and "another config" in other.stderr
    resumed = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, env=env, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert "done: 3000 env steps" in resumed.stdout


def test_oracle_demonstrations_go_into_the_her_buffer_as_whole_episodes():
    from worker.training.demonstrations import add_oracle_demonstrations

    config = TrainConfig(**SMOKE, overrides={"max_episode_steps": 250, "learning_starts": 251, "buffer_size": 1000})
    preset = config.resolved_preset()
    env = make_env(config, preset)
    try:
        model = build_model(config, preset, env, "cpu")
        stats = add_oracle_demonstrations(model, env, episodes=2, seed=0)
        buf = model.replay_buffer
        assert stats.episodes == 2 and stats.env_steps == 500 and stats.successes == 2  # the oracle inserts and holds
        assert buf.pos == 500 and list(buf.ep_length[:500, 0]) == [250] * 500  # two closed episodes HER can sample
        assert buf.rewards[:500, 0].sum() > 0 and buf.rewards[249, 0] == 1.0  # each ends inserted
        assert buf.timeouts[249, 0] and buf.timeouts[499, 0]  # time-limit ends, not terminal states
        assert float(abs(buf.actions[:500]).max()) <= 1.0
        batch = buf.sample(64)  # relabelled by HER without error
        assert batch.rewards.shape == (64, 1)
    finally:
        env.close()


def test_noisy_demonstrations_store_the_executed_actions():
    from worker.training.demonstrations import add_oracle_demonstrations

    config = TrainConfig(**SMOKE, overrides={"max_episode_steps": 250, "learning_starts": 251, "buffer_size": 1000})
    preset = config.resolved_preset()
    env = make_env(config, preset)
    try:
        clean, noisy = build_model(config, preset, env, "cpu"), build_model(config, preset, env, "cpu")
        add_oracle_demonstrations(clean, env, episodes=1, seed=0)
        add_oracle_demonstrations(noisy, env, episodes=1, seed=0, noise=0.1)
        a, b = clean.replay_buffer.actions[:250, 0], noisy.replay_buffer.actions[:250, 0]
        assert np.abs(a[0] - b[0]).max() > 0.01  # the first action already differs by the noise
        assert float(np.abs(b).max()) <= 1.0  # clipped into the action box
        # the states differ from the first step on: the noisy episode left the oracle's path
        assert np.abs(clean.replay_buffer.observations["observation"][1] - noisy.replay_buffer.observations["observation"][1]).max() > 0
    finally:
        env.close()


def test_a_run_with_demonstrations_reports_them_apart_from_its_env_steps(tmp_path):
    sink = ListSink()
    result = train(TrainConfig(**SMOKE, demonstrations=1), tmp_path / "run", sink=sink)
    assert result.env_steps == 300  # the run's own steps only
    demo = {p.name: p.value for p in sink.points if p.name.startswith("train/demonstration")}
    assert demo == {"train/demonstration_env_steps": 30.0, "train/demonstration_successes": 0.0}
    with pytest.raises(ValidationError, match="demonstrations"):
        TrainConfig(**SMOKE, demonstrations=-1)


def test_a_retry_before_the_first_checkpoint_writes_the_demonstration_points_once(tmp_path):
    """A first attempt that died before its first checkpoint had written its demonstration points (env step 0);
    the retry starts from scratch, adds the demonstrations again and must not store their points twice (the
    database sink's unique key would refuse the second)."""
    from worker.training.sinks import MetricPoint

    sink = ListSink()
    sink.write([MetricPoint("train/demonstration_env_steps", 30.0, 0, 0, 0.0), MetricPoint("train/episode_success", 0.0, 30, 1, 1.0)])
    train(TrainConfig(**SMOKE, demonstrations=1, epochs=2), tmp_path / "run", sink=sink, resume=True)
    names = [(p.name, p.env_steps) for p in sink.points]
    assert names.count(("train/demonstration_env_steps", 0)) == 1 and names.count(("train/episode_success", 30)) == 1


def test_a_run_stored_before_a_config_field_existed_still_resumes(tmp_path):
    """A field added to TrainConfig with a default (here: demonstrations) must not make an older run directory
    look like another run's; a real difference still does."""
    config = TrainConfig(**SMOKE, epochs=2)
    train(config, tmp_path / "run")
    path = tmp_path / "run" / "config.json"
    record = json.loads(path.read_text())
    del record["config"]["demonstrations"]
    path.write_text(json.dumps(record))
    assert train(config, tmp_path / "run", resume=True).epochs == 2
    with pytest.raises(ValueError, match="another config"):
        train(TrainConfig(**SMOKE, epochs=2, demonstrations=1), tmp_path / "run", resume=True)


class _Episodes(__import__("gymnasium").Env):
    """One-step episodes whose success the test sets (a unit test of the curriculum's rule only)."""

    observation_space = __import__("gymnasium").spaces.Discrete(1)
    action_space = __import__("gymnasium").spaces.Discrete(1)

    def __init__(self):
        self.success = False
        self.offsets = []

    def reset(self, *, seed=None, options=None):
        self.offsets.append(options["initial_offset"])
        return 0, {}

    def step(self, action):
        return 0, 0.0, False, True, {"is_success": self.success}


def test_start_spread_curriculum_widens_on_success_and_narrows_on_failure():
    from worker.training import curriculum as cur

    inner = _Episodes()
    env = cur.StartSpreadCurriculum(inner, target=0.03)

    def episodes(n, success):
        inner.success = success
        for _ in range(n):
            env.reset()
            _, _, _, _, info = env.step(0)
        return info

    assert episodes(cur.WINDOW - 1, True)["curriculum_initial_offset"] == cur.START  # not a whole window yet
    episodes(1, True)
    assert env.offset == cur.START + cur.STEP
    episodes(3 * cur.WINDOW, True)
    assert env.offset == 0.03  # never past the target
    episodes(cur.WINDOW, False)
    assert env.offset == 0.02
    episodes(cur.WINDOW // 4, True)
    episodes(cur.WINDOW - cur.WINDOW // 4, False)  # a quarter inserted: between the thresholds, no change
    assert env.offset == 0.02
    assert set(inner.offsets) == {0.01, 0.02, 0.03}  # each reset asked the env for the current spread


def test_a_curriculum_run_trains_from_the_narrow_spread_and_resumes_where_it_was(tmp_path):
    config = TrainConfig(**SMOKE, epochs=4, curriculum="start_spread", initial_offset=0.1)
    sink = ListSink()
    train(config, tmp_path / "run", sink=sink)
    spreads = [p.value for p in sink.points if p.name == "train/curriculum_initial_offset"]
    assert spreads == [0.01] * 4  # one per training episode; no window of 20 yet
    latest = tmp_path / "run" / "checkpoints" / "latest" / "counters.json"
    counters = Counters.load(latest)
    assert counters.curriculum_offset == 0.01
    counters.curriculum_offset = 0.07  # as if it had widened
    counters.save(latest)
    # Resume with a longer budget (the budget is part of the stored config: rewrite it as a longer run's).
    config2 = TrainConfig(**SMOKE, epochs=6, curriculum="start_spread", initial_offset=0.1)
    record = json.loads((tmp_path / "run" / "config.json").read_text())
    record["config"] = config2.model_dump()
    record["preset"] = config2.resolved_preset().model_dump()
    (tmp_path / "run" / "config.json").write_text(json.dumps(record))
    sink = ListSink()
    train(config2, tmp_path / "run", sink=sink, resume=True)
    assert [p.value for p in sink.points if p.name == "train/curriculum_initial_offset"] == [0.07, 0.07]


def test_a_checkpoint_holds_only_the_filled_rows_and_restores_them_exactly(tmp_path):
    """The buffer's rows, episode bookkeeping and position round-trip exactly, before and after it wraps; the file
    grows with the transitions held, not with the capacity; a buffer of another capacity is refused."""
    import numpy as np

    config = TrainConfig(**SMOKE, overrides={"buffer_size": 5000})
    preset = config.resolved_preset()
    env = make_env(config, preset)
    try:
        model = build_model(config, preset, env, "cpu")
        model.learn(total_timesteps=95)  # 3 whole episodes and 5 steps of a fourth
        buf = model.replay_buffer
        small = replay_buffer.save_filled(buf, tmp_path / "a.npz")
        model.learn(total_timesteps=400, reset_num_timesteps=False)
        big = replay_buffer.save_filled(buf, tmp_path / "b.npz")
        assert 4 * small < big < 6.5 * small  # ~5x the transitions, ~5x the bytes
        assert big < replay_buffer.legacy_size_bytes(buf) / 3  # SB3's pickle holds all 5000 slots
        fresh = build_model(config, preset, env, "cpu").replay_buffer
        replay_buffer.load_filled(fresh, tmp_path / "b.npz")
        assert (fresh.pos, fresh.full) == (buf.pos, buf.full) and list(fresh._current_ep_start) == list(buf._current_ep_start)
        for name in replay_buffer.ROW_ARRAYS:
            assert np.array_equal(getattr(fresh, name), getattr(buf, name)), name
        for k in buf.observations:
            assert np.array_equal(fresh.observations[k], buf.observations[k])
            assert np.array_equal(fresh.next_observations[k], buf.next_observations[k])
        # Wrapped: a 300-slot buffer after 995 steps holds its full capacity.
        small_cfg = TrainConfig(**SMOKE, overrides={"buffer_size": 300})
        wrapped = build_model(small_cfg, small_cfg.resolved_preset(), env, "cpu")
        wrapped.learn(total_timesteps=400)
        assert wrapped.replay_buffer.full
        replay_buffer.save_filled(wrapped.replay_buffer, tmp_path / "c.npz")
        again = build_model(small_cfg, small_cfg.resolved_preset(), env, "cpu").replay_buffer
        replay_buffer.load_filled(again, tmp_path / "c.npz")
        assert again.full and np.array_equal(again.ep_length, wrapped.replay_buffer.ep_length)
        with pytest.raises(ValueError, match="holds a buffer of 300 x 1 transitions; this model's holds 5000 x 1"):
            replay_buffer.load_filled(fresh, tmp_path / "c.npz")
    finally:
        env.close()


def test_a_checkpoint_written_before_the_row_format_still_resumes(tmp_path):
    """Checkpoints of earlier versions hold SB3's pickle (replay_buffer.pkl): a resume reads it."""
    config = TrainConfig(**SMOKE, epochs=3)
    train(config, tmp_path / "run")
    latest = tmp_path / "run" / "checkpoints" / "latest"
    from stable_baselines3 import SAC

    env = make_env(config, config.resolved_preset())
    model = SAC.load(latest / "model.zip", env=env)
    replay_buffer.load_filled(model.replay_buffer, latest / "replay_buffer.npz")
    model.save_replay_buffer(latest / "replay_buffer.pkl")  # as an old checkpoint
    held = model.replay_buffer.size()
    env.close()
    (latest / "replay_buffer.npz").unlink()
    result = train(TrainConfig(**SMOKE, epochs=3), tmp_path / "run", resume=True)
    assert result.epochs == 3 and held > 60
    # The resumed run's checkpoint (the new format) holds what the old pickle held: it was restored from it.
    import json

    import numpy as np

    with np.load(latest / "replay_buffer.npz") as npz:
        assert json.loads(npz["header"].tobytes().decode())["rows"] == held


# --- physical_reward: HER relabels with each transition's contact depth ----------------------------------------

def _contact_buffer(env, size=200):
    from stable_baselines3.common.vec_env import DummyVecEnv

    vec = DummyVecEnv([lambda: env])
    return replay_buffer.ContactHerReplayBuffer(size, env.observation_space, env.action_space, env=vec,
                                                n_sampled_goal=4, goal_selection_strategy="future")


def _inserted_episode(buffer, env, depths_mm):
    """One episode whose every step is at the inserted pose, each with its contact depth (and its env reward)."""
    obs, _ = env.reset(seed=0)
    inserted = {k: v.copy() for k, v in obs.items()}
    inserted["achieved_goal"] = inserted["desired_goal"].copy()
    batch = {k: v[None] for k, v in inserted.items()}
    for i, depth in enumerate(depths_mm):
        info = {"penetration_mm": depth, "is_success": True, "TimeLimit.truncated": i == len(depths_mm) - 1}
        reward = env.unwrapped.compute_reward(inserted["achieved_goal"], inserted["desired_goal"], info)
        buffer.add(batch, batch, np.zeros((1, *env.action_space.shape), np.float32), np.array([reward], np.float32),
                   np.array([i == len(depths_mm) - 1]), [info])


def test_a_contact_buffer_relabels_with_the_depth_each_transition_had_and_checkpoints_it(tmp_path):
    """Every relabelled goal of an inserted episode is a success by pose; with ``physical_reward`` the buffer's
    rewards are 0.0 on the rows that pressed past half the clearance and 1.0 on the gentle ones, also after its
    rows went through a checkpoint; a checkpoint without the depths is refused; a plain HER buffer (no infos) would
    not relabel at all."""
    env = gym_env(clearance_mm=0.5, physical_reward=True)
    try:
        for depth, expected in ((0.1, 1.0), (0.3, 0.0)):
            buf = _contact_buffer(env)
            _inserted_episode(buf, env, [depth] * 20)
            assert set(buf.sample(64).rewards.flatten().tolist()) == {expected}
            replay_buffer.save_filled(buf, tmp_path / f"{depth}.npz")
            fresh = _contact_buffer(env)
            replay_buffer.load_filled(fresh, tmp_path / f"{depth}.npz")
            assert [row[0] for row in fresh.infos[:20]] == [{"penetration_mm": depth}] * 20
            assert set(fresh.sample(64).rewards.flatten().tolist()) == {expected}
        from stable_baselines3 import HerReplayBuffer
        from stable_baselines3.common.vec_env import DummyVecEnv

        plain = HerReplayBuffer(200, env.observation_space, env.action_space, env=DummyVecEnv([lambda: env]))
        _inserted_episode(plain, env, [0.1] * 20)
        with pytest.raises(ValueError, match="needs each transition's info with 'penetration_mm'"):
            plain.sample(64)
        penalised = gym_env(clearance_mm=0.5, physical_reward=True, press_penalty=2.0)
        try:  # press_penalty: the relabelled pressed rows are -2.0, the gentle ones still 1.0
            for depth, expected in ((0.1, 1.0), (0.3, -2.0)):
                buf = _contact_buffer(penalised)
                _inserted_episode(buf, penalised, [depth] * 20)
                assert set(buf.sample(64).rewards.flatten().tolist()) == {expected}
        finally:
            penalised.close()
        replay_buffer.save_filled(plain, tmp_path / "plain.npz")
        with pytest.raises(ValueError, match="holds no penetration_mm per transition"):
            replay_buffer.load_filled(_contact_buffer(env), tmp_path / "plain.npz")
    finally:
        env.close()


def gym_env(**options):
    import gymnasium as gym

    import envs

    return gym.make(envs.ENV_ID, max_episode_steps=30, **options)


def test_a_physical_reward_run_keeps_the_contact_depths_in_its_buffers_and_resumes(tmp_path):
    """A run with ``physical_reward`` (and its demonstrations in their own buffer) trains through: both its buffers
    keep every row's contact depth, its checkpoint holds them, and a stopped run resumes from it."""
    config = TrainConfig(**{**SMOKE, "clearance_mm": 0.5}, physical_reward=True, demonstrations=2, demo_batch_share=0.5)
    assert build_model(config, config.resolved_preset(), make_env(config, config.resolved_preset()), "cpu").replay_buffer_class \
        is replay_buffer.ContactHerReplayBuffer
    calls = {"n": 0}

    def stop_after_100_steps():
        calls["n"] += 1
        return calls["n"] >= 100

    run = tmp_path / "run"
    assert train(config, run, stop_requested=stop_after_100_steps).stopped
    latest = run / "checkpoints" / "latest"
    with np.load(latest / "replay_buffer.npz") as npz:
        depths, rows = npz["infos.penetration_mm"], npz["rewards"].shape
    assert depths.shape == rows and rows[0] > 60 and np.all(depths >= 0.0)
    with np.load(latest / "demo_buffer.npz") as npz:
        assert npz["infos.penetration_mm"].shape == (60, 1)  # 2 demonstrations of 30 steps
    result = train(config, run, resume=True)
    assert not result.stopped and result.env_steps == 300
    assert "physrew" in __import__("jobs.config", fromlist=["run_name"]).run_name(config.model_dump())


# --- terminate_on_press: a training episode ends at a press ---------------------------------------------------

def _pushed_oracle_episode(make_env, wrap: bool, push_steps: int, inserted_steps: int = 400):
    """The oracle's joint-position insertion at 0.5 mm (seed 1) with ``push_steps`` of its hardest sideways push once
    inserted (tests/envs/test_oracle.py: it sinks the peg past the bound), through ``EndOnPress`` or not; it stops
    when the episode ends or after ``inserted_steps`` inserted steps. Returns (reward, terminated, info) per step."""
    from envs.oracle import InsertionOracle
    from worker.training.curriculum import EndOnPress

    env = make_env(action_space="joint_position", clearance_mm=0.5, terminate_on_success=False, physical_reward=True)
    stepped = EndOnPress(env) if wrap else env
    stepped.reset(seed=1)
    oracle = InsertionOracle(env, side_push_steps=push_steps)
    oracle.reset()
    steps = []
    for _ in range(400):
        _, reward, terminated, truncated, info = stepped.step(oracle.act())
        steps.append((reward, terminated, info))
        if terminated or truncated or sum(i["is_success"] for _, _, i in steps) >= inserted_steps:
            break
    return steps


def test_a_press_ends_a_training_episode_at_its_first_inserted_step_past_the_bound(make_env):
    """``EndOnPress``: the pushed episode is the unwrapped one step for step up to the first inserted step whose
    contact reaches half the clearance, and ends there (terminated, reward 0, ``pressed``); unwrapped it goes on.
    A gentle insertion is never ended so."""
    free = _pushed_oracle_episode(make_env, wrap=False, push_steps=30)
    deep = [n for n, (_, _, info) in enumerate(free) if info["is_success"] and info["penetration_mm"] >= 0.25]
    assert deep, "the hardest push must press past the bound (tests/envs/test_oracle.py)"
    ended = _pushed_oracle_episode(make_env, wrap=True, push_steps=30)
    assert len(ended) == deep[0] + 1 < len(free)
    assert [r for r, _, _ in ended] == [r for r, _, _ in free[:len(ended)]]  # the same episode until then
    reward, terminated, info = ended[-1]
    assert terminated and info["pressed"] and reward == 0.0 and not info["is_physical_success"]
    assert not any(t or i["pressed"] for _, t, i in ended[:-1])
    assert not free[deep[0]][1]  # unwrapped, the press ends nothing
    gentle = _pushed_oracle_episode(make_env, wrap=True, push_steps=0, inserted_steps=40)
    assert sum(i["is_success"] for _, _, i in gentle) == 40 and not any(t or i["pressed"] for _, t, i in gentle)


def test_terminate_on_press_wraps_the_training_env_only_and_logs_each_episode(tmp_path):
    """The option wraps the training episodes (not the evaluations'), logs ``train/episode_pressed`` once per
    training episode, marks the run's name, and needs the physical reward (an error that names both)."""
    from jobs.config import run_name
    from worker.training.curriculum import EndOnPress
    from worker.training.train import _RunEnvs

    def wrappers(env):
        found = []
        while hasattr(env, "env"):
            found.append(type(env))
            env = env.env
        return found

    config = TrainConfig(**{**SMOKE, "clearance_mm": 0.5}, physical_reward=True, terminate_on_press=True)
    run_envs = _RunEnvs.make(config, config.resolved_preset())
    try:
        assert EndOnPress in wrappers(run_envs.train) and EndOnPress not in wrappers(run_envs.eval)
    finally:
        run_envs.close()
    plain = TrainConfig(**{**SMOKE, "clearance_mm": 0.5}, physical_reward=True)
    run_envs = _RunEnvs.make(plain, plain.resolved_preset())
    try:
        assert EndOnPress not in wrappers(run_envs.train)
    finally:
        run_envs.close()
    sink = ListSink()
    train(config, tmp_path / "run", sink=sink)
    pressed = [p for p in sink.points if p.name == "train/episode_pressed"]
    episodes = [p for p in sink.points if p.name == "train/episode_length"]
    assert len(pressed) == len(episodes) == 10 and {p.value for p in pressed} <= {0.0, 1.0}
    assert run_name(config.model_dump()).endswith("-physrew-endpress")
    with pytest.raises(ValidationError, match=r"terminate_on_press=True needs physical_reward=True"):
        TrainConfig(**{**SMOKE, "clearance_mm": 0.5}, terminate_on_press=True)


# --- clearance_mm_start: a clearance curriculum ----------------------------------------------------------------

def test_the_clearance_schedule_moves_training_to_the_run_clearance_at_the_next_reset():
    from worker.training.curriculum import ClearanceSchedule

    env = ClearanceSchedule(gym_env(clearance_mm=2.0), gym_env(clearance_mm=0.5))
    try:
        env.reset(seed=0)
        assert env.clearance_mm == 2.0 and env.unwrapped.geometry.clearance_mm == 2.0
        env.switch()
        env.step(env.action_space.sample())
        assert env.clearance_mm == 2.0  # the episode in progress ends in the hole it began in
        env.reset(seed=1)
        assert env.clearance_mm == 0.5 and env.unwrapped.geometry.clearance_mm == 0.5 and env.switched
        resumed = ClearanceSchedule(gym_env(clearance_mm=2.0), gym_env(clearance_mm=0.5), switched=True)
        resumed.reset(seed=0)
        assert resumed.clearance_mm == 0.5
        resumed.close()
        # the run's clearance env is seeded from the run's own stream at the switch: two runs of one seed agree
        starts = []
        for _ in range(2):
            twin = ClearanceSchedule(gym_env(clearance_mm=2.0), gym_env(clearance_mm=0.5))
            twin.reset(seed=3)
            twin.switch()
            starts.append(twin.reset()[0]["observation"])
            twin.close()
        assert np.array_equal(starts[0], starts[1])
    finally:
        env.close()


def test_a_clearance_curriculum_trains_wide_until_an_evaluation_inserts_enough(tmp_path, monkeypatch):
    """``clearance_mm_start``: training episodes in the wider hole until an evaluation (at the run's clearance)
    inserts in ``clearance_switch_at`` of its episodes, then at the run's clearance for good (a worse evaluation
    does not move it back); logged as ``train/clearance_mm`` with each evaluation; the switch's env steps are in
    the counters, and a resume from them trains at the run's clearance. The smoke preset never inserts, so the
    evaluations' rates are given here (the one layer replaced)."""
    from worker.training import train as train_module
    from worker.training.callbacks import EvalOutcome

    rates = iter([0.0, 0.8, 0.0, 0.0, 0.6])  # evaluations at epochs 2, 4, 6, 8 and 10 (the end)
    monkeypatch.setattr(train_module, "evaluate_policy_success", lambda *a: EvalOutcome(
        success_rate=(r := next(rates)), mean_episode_length=30.0, physical_success_rate=r / 2, max_penetration_mm=0.0))
    config = TrainConfig(**{**SMOKE, "clearance_mm": 0.5}, clearance_mm_start=2.0, clearance_switch_at=0.75)
    sink = ListSink()
    result = train(config, tmp_path / "run", sink=sink)
    # the run's best and final successes are both the physical ones (not the inserted 0.8 and 0.6)
    assert (result.best_success_rate, result.final_success_rate) == (0.4, 0.3)
    # switched by the second evaluation (inserted 0.8 >= 0.75; its physical 0.4 does not matter): the episode then
    # under way (epoch 5) was already reset into 2 mm, so the third evaluation (epoch 6) logs the first at 0.5 mm
    assert [p.value for p in sink.points if p.name == "train/clearance_mm"] == [2.0, 2.0, 0.5, 0.5, 0.5]
    counters = Counters.load(tmp_path / "run" / "checkpoints" / "latest" / "counters.json")
    assert counters.clearance_switched_at == 120  # 4 episodes of 30 steps

    calls = {"n": 0}

    def stop_after_100_steps():
        calls["n"] += 1
        return calls["n"] >= 100

    monkeypatch.setattr(train_module, "evaluate_policy_success", lambda *a: EvalOutcome(
        success_rate=0.0, mean_episode_length=30.0, physical_success_rate=0.0, max_penetration_mm=0.0))
    run = tmp_path / "resumed"
    assert train(config, run, stop_requested=stop_after_100_steps).stopped
    path = run / "checkpoints" / "latest" / "counters.json"
    saved = Counters.load(path)
    assert saved.clearance_switched_at is None
    saved.clearance_switched_at = 60
    saved.save(path)
    sink = ListSink()
    train(config, run, resume=True, sink=sink)
    assert {p.value for p in sink.points if p.name == "train/clearance_mm"} == {0.5}


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"clearance_mm_start": 0.5}, "clearance_mm_start=0.5 must be wider than clearance_mm=0.5"),
        ({"clearance_mm_start": 0.2}, "clearance_mm_start=0.2 must be wider than clearance_mm=0.5"),
        ({"clearance_mm_start": 11.0}, "less than or equal to 10"),
        ({"clearance_switch_at": 0.5}, "clearance_switch_at=0.5 needs clearance_mm_start"),
        ({"clearance_mm_start": 2.0, "clearance_switch_at": 0.0}, "greater than 0"),
        ({"physical_reward": "yes"}, "physical_reward"),
        ({"press_penalty": 1.0}, "press_penalty=1 needs physical_reward=True"),
        ({"physical_reward": True, "press_penalty": 11.0}, "less than or equal to 10"),
        ({"physical_reward": True, "press_penalty": -1.0}, "greater than or equal to 0"),
    ],
)
def test_clearance_curriculum_and_physical_reward_errors_name_the_field(changes, message):
    with pytest.raises(ValidationError) as err:
        TrainConfig(**{**SMOKE, "clearance_mm": 0.5}, **changes)
    assert message in str(err.value)


def test_a_clearance_curriculum_is_in_the_run_name():
    from jobs.config import run_name

    base = {**SMOKE, "clearance_mm": 0.5}
    assert run_name(TrainConfig(**base, clearance_mm_start=2.0).model_dump()).endswith("-from2mm")
    assert run_name(TrainConfig(**base, clearance_mm_start=2.0, clearance_switch_at=0.8).model_dump()).endswith("-from2mm-at0.8")
    assert "from" not in run_name(TrainConfig(**base).model_dump())
    assert run_name(TrainConfig(**base, physical_reward=True, press_penalty=2.0).model_dump()).endswith("-physrew-presspen2")


# --- init_from_run: a fine-tune ----------------------------------------------------------------------------------

def test_a_fine_tune_refuses_a_model_of_another_structure_and_needs_its_model_file(tmp_path):
    """``initialise_from`` checks every tensor of the policy before it copies any (a source with other networks is
    a clear error naming the tensor); ``train`` with ``init_from_run`` needs the source's model file, and refuses
    one without the option."""
    from worker.training.train import initialise_from

    small = TrainConfig(**SMOKE, overrides={"net_arch_pi": [8, 8]})
    config = TrainConfig(**SMOKE)
    env = make_env(config, config.resolved_preset())
    try:
        build_model(small, small.resolved_preset(), env, "cpu").save(tmp_path / "small.zip")
        model = build_model(config, config.resolved_preset(), env, "cpu")
        before = {k: v.clone() for k, v in model.policy.state_dict().items()}
        with pytest.raises(ValueError, match=r"another policy structure: actor\.latent_pi\.0\.bias is \(8,\) there, \(16,\) here"):
            initialise_from(model, tmp_path / "small.zip")
        assert all(torch.equal(v, model.policy.state_dict()[k]) for k, v in before.items())  # nothing copied
    finally:
        env.close()
    with pytest.raises(ValueError, match="init_from_run=3 needs the model file of that run"):
        train(TrainConfig(**SMOKE, init_from_run=3), tmp_path / "run")
    with pytest.raises(ValueError, match="init_model only comes with init_from_run"):
        train(config, tmp_path / "run", init_model=tmp_path / "small.zip")


def test_a_fine_tune_takes_its_sources_optimiser_state_only_with_init_optimizers(tmp_path):
    """``init_optimizers``: the actor's and the critics' Adam state (step counts, moment estimates) come from the
    source, at the fine-tune's own learning rate; without it the optimisers start empty (SB3's fresh Adam)."""
    from worker.training.train import initialise_from

    config = TrainConfig(**SMOKE)
    env = make_env(config, config.resolved_preset())
    try:
        source = build_model(config, config.resolved_preset(), env, "cpu")
        for optimizer, module in ((source.actor.optimizer, source.actor), (source.critic.optimizer, source.critic)):
            optimizer.zero_grad()
            sum(p.square().sum() for p in module.parameters() if p.requires_grad).backward()
            optimizer.step()  # one Adam step: a state to carry over
            for group in optimizer.param_groups:
                group["lr"] = 0.123
        source.save(tmp_path / "source.zip")
        saved = {name: opt.state_dict()["state"] for name, opt in (("actor", source.actor.optimizer), ("critic", source.critic.optimizer))}
        assert saved["actor"] and saved["critic"]

        fresh = build_model(config, config.resolved_preset(), env, "cpu")
        initialise_from(fresh, tmp_path / "source.zip")
        assert not fresh.actor.optimizer.state_dict()["state"] and not fresh.critic.optimizer.state_dict()["state"]

        carried = build_model(config, config.resolved_preset(), env, "cpu")
        initialise_from(carried, tmp_path / "source.zip", optimizers=True)
        for name, optimizer in (("actor", carried.actor.optimizer), ("critic", carried.critic.optimizer)):
            state = optimizer.state_dict()["state"]
            assert state.keys() == saved[name].keys()
            for index, entry in state.items():
                for key in ("step", "exp_avg", "exp_avg_sq"):
                    assert torch.equal(torch.as_tensor(entry[key]), torch.as_tensor(saved[name][index][key])), (name, index, key)
            assert [g["lr"] for g in optimizer.param_groups] == [carried.lr_schedule(1.0)] * len(optimizer.param_groups)
    finally:
        env.close()
    with pytest.raises(ValidationError, match="init_optimizers=True needs init_from_run"):
        TrainConfig(**SMOKE, init_optimizers=True)
