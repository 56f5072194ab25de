"""The training function: SB3 SAC + HerReplayBuffer on DualArmPegInHole-v0, from one validated config.

Run directory layout::

    config.json                 the validated config and the resolved preset
    metrics.jsonl               metric points (with the file sink)
    checkpoints/latest/         model.zip, replay_buffer.npz (its filled rows), counters.json: enough to resume
                                (and labelled_states.npz: a DAgger run's labels)
    checkpoints/best/model.zip  the model at its best evaluation
    model.zip                   the final model: plain ``stable_baselines3.SAC.load(path)`` loads it
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
import warnings
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC, HerReplayBuffer
from stable_baselines3.common.utils import FloatSchedule, LinearSchedule

import envs
from worker.training import replay_buffer
from jobs.artifacts import RunLayout
from jobs.seeds import EVAL_SEED_OFFSET, SEED_STRIDE
from worker.training.callbacks import (
    Counters, EpisodeMetrics, PeriodicCheckpoint, PeriodicEvaluation, RunState, StopOnRequest, TrainingCallbacks,
    evaluate_policy_success,
)
from jobs.config import Preset, SacSettings, TrainConfig
from worker.training.curriculum import ClearanceSchedule, EndOnPress, StartSpreadCurriculum
from worker.training.demo_sac import CountingSAC, DemoPolicy, DemoSAC, NormalizingExtractor
from worker.training.demo_starts import DemoStarts
from worker.training.demonstrations import (
    STATE_ONLY_ORACLE, LabelledStates, StoppedBeforeLearning, add_oracle_demonstrations, label_rollouts, load_trajectories,
    save_trajectories,
)
from worker.training.sinks import JsonlFileSink, MetricPoint, MetricSink



@dataclasses.dataclass(frozen=True)
class TrainResult:
    run_dir: Path
    env_steps: int
    epochs: int
    gradient_steps: int
    wall_time_s: float
    best_success_rate: float
    final_success_rate: float | None
    model_path: Path | None
    stopped: bool  # True if a stop request ended it early (a checkpoint was written; resume continues)
    learn_wall_time_s: float = 0.0  # inside SB3's learn() (with the hooks), this call only


def make_env(config: TrainConfig, preset: Preset, clearance_mm: float | None = None) -> gym.Env:
    """The run's env (at ``clearance_mm`` instead of the run's own where given: a clearance curriculum's start)."""
    options = config.env_options()
    if clearance_mm is not None:
        options["clearance_mm"] = clearance_mm
    return gym.make(envs.ENV_ID, max_episode_steps=preset.env.max_episode_steps, **options)


def algorithm_class(config: TrainConfig) -> type[SAC]:
    """SB3's ``SAC`` (as ``CountingSAC``, which counts its gradient steps) for the plain recipe; ``DemoSAC`` (the
    same update plus the demonstration terms) when any option of the demonstration recipe is on."""
    return DemoSAC if config.uses_demo_sac() else CountingSAC


def build_model(config: TrainConfig, preset: Preset, env: gym.Env, device: str) -> SAC:
    s = preset.sac
    # What shapes the networks is read from one place, the structure a fine-tune's source must share.
    structure = config.policy_structure(preset)
    policy_kwargs = {"net_arch": {"pi": structure["net_arch_pi"], "qf": structure["net_arch_qf"]}, "activation_fn": torch.nn.ReLU}
    extra = {}
    policy = "MultiInputPolicy"
    if structure["demonstration-aware SAC"]:
        # The policy class and extractor are SB3's unless LayerNorm or standardisation need this project's (a
        # zip that names them loads with plain SAC.load where this package is importable).
        if structure["critic_layer_norm"]:
            policy = DemoPolicy
            policy_kwargs["critic_layer_norm"] = True
        if structure["joint_residual"]:
            policy = DemoPolicy
            policy_kwargs["joint_residual"] = joint_residual_spec()
        if structure["normalize_observations"]:
            policy_kwargs["features_extractor_class"] = NormalizingExtractor
        extra = {"demo_batch_share": config.demo_batch_share, "bc_weight": config.bc_weight, "q_filter": config.q_filter,
                 "bc_pretrain_steps": config.bc_pretrain_steps, "bc_on_samples": config.bc_on_samples,
                 "actor_freeze_steps": config.actor_freeze_steps, "anchor_weight": config.anchor_weight}
    return algorithm_class(config)(
        policy,
        env,
        learning_rate=learning_rate_schedule(s),
        buffer_size=s.buffer_size,
        learning_starts=s.learning_starts,
        batch_size=s.batch_size,
        tau=s.tau,
        gamma=s.gamma,
        train_freq=(s.train_freq, s.train_freq_unit),
        gradient_steps=s.gradient_steps,
        ent_coef=s.ent_coef,
        replay_buffer_class=her_buffer_class(config),
        replay_buffer_kwargs={"n_sampled_goal": s.n_sampled_goal, "goal_selection_strategy": s.goal_selection_strategy},
        policy_kwargs=policy_kwargs,
        seed=config.seed,
        device=device,
        verbose=0,
        **extra,
    )


def learning_rate_schedule(s: SacSettings) -> float | LinearSchedule:
    """The optimisers' learning rate: ``learning_rate`` throughout, or annealed linearly to
    ``learning_rate_final`` over the budget (SB3 evaluates it at every gradient phase from the progress
    ``1 - num_timesteps / total``, which a resumed run computes from the whole budget again). An SB3 class, so
    that a zip that saved it loads with plain ``SAC.load``."""
    if s.learning_rate_final is None or s.learning_rate_final_at is not None:
        return s.learning_rate  # constant (a switch at a success is made by ``switch_learning_rate``)
    return LinearSchedule(s.learning_rate, s.learning_rate_final, 1.0)


def switch_learning_rate(model: SAC, s: SacSettings, counters: Counters) -> None:
    """``learning_rate_final_at``: once the run's best evaluation reached it, the rate is ``learning_rate_final``
    from the next gradient phase on. Decided from the counters (the best success is checkpointed), so that a
    resumed run switches again; the model's ``learning_rate`` is changed too, from which SB3's load rebuilds the
    schedule (an SB3 class: the zip still loads with plain ``SAC.load``)."""
    if s.learning_rate_final_at is None or counters.best_success_rate < s.learning_rate_final_at:
        return
    model.learning_rate = s.learning_rate_final
    model.lr_schedule = FloatSchedule(s.learning_rate_final)


def joint_residual_spec() -> dict:
    """Where the actor of ``joint_residual`` finds q in the observation and how an absolute target is scaled
    (``envs.dual_arm_env``'s observation layout, ``JointPositionController``'s band and rate limit)."""
    from envs.controllers import JointPositionController
    from envs.dual_arm_env import ARM_OBS_DIM, ARM_OBS_LAYOUT, Q_HOME, Q_SCALE

    band = JointPositionController.target_band_rad
    q = ARM_OBS_LAYOUT["q"]
    return {
        "index": [arm * ARM_OBS_DIM + i for arm in range(2) for i in range(q.start, q.stop)],
        "q_scale": float(Q_SCALE),
        "q_home": np.concatenate(Q_HOME).tolist(),
        "band": float(band),
        "scale": float(JointPositionController.dq_max / band),
    }


def her_buffer_class(config: TrainConfig) -> type[HerReplayBuffer]:
    """SB3's HER buffer, or for ``physical_reward`` the one that keeps the contact depth its relabelling needs."""
    return replay_buffer.ContactHerReplayBuffer if config.physical_reward else HerReplayBuffer


def uses_demo_buffer(config: TrainConfig) -> bool:
    """The demonstrations go into a buffer of their own (sampled at ``demo_batch_share`` of every batch) rather
    than into the policy's."""
    return config.demonstrations > 0 and config.demo_batch_share > 0


def make_demo_buffer(model: SAC, config: TrainConfig, preset: Preset) -> HerReplayBuffer:
    """An empty HER buffer like the policy's, sized for the run's demonstrations."""
    s = preset.sac
    return her_buffer_class(config)(
        # one row more than the episodes can fill: a HER buffer that wraps exactly at an episode's end computes
        # that episode's length as 0 and never samples it
        config.demonstrations * preset.env.max_episode_steps + 1, model.observation_space, model.action_space,
        env=model.get_env(), device=model.device, n_sampled_goal=s.n_sampled_goal,
        goal_selection_strategy=s.goal_selection_strategy,
    )


def resolve_device(device: str) -> str:
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device not in ("cpu", "cuda"):
        raise ValueError(f"device must be one of ['auto', 'cpu', 'cuda'] (got {device!r})")
    return device


def train(
    config: TrainConfig,
    run_dir: Path,
    *,
    sink: MetricSink | None = None,
    stop_requested: Callable[[], bool] = lambda: False,
    resume: bool = False,
    progress_bar: bool = False,
    device: str = "auto",
    torch_threads: int | None = 1,
    on_progress: Callable[[int, int | None, int], None] | None = None,
    init_model: Path | None = None,
) -> TrainResult:
    """Train one run into ``run_dir``; with ``resume=True`` continue from its latest checkpoint (if any).

    ``init_model``: the model file of ``config.init_from_run`` (a fine-tune; the worker finds it in the artifact
    store), which a run without a checkpoint starts from (``initialise_from``); required with ``init_from_run``,
    refused without it.

    ``stop_requested`` is checked every env step; a stop writes a checkpoint and returns early.
    ``torch_threads``: one per process was fastest on a 2-core CPU (``None`` leaves torch's default).
    """
    preset = config.resolved_preset()
    if (config.init_from_run is None) != (init_model is None):
        raise ValueError(f"init_from_run={config.init_from_run} needs the model file of that run (init_model) and "
                         f"init_model only comes with init_from_run (got {init_model}); a worker resolves it from "
                         "the artifact store, so a fine-tune is queued (dualarm submit), not trained locally")
    device = resolve_device(device)
    if torch_threads is not None:
        torch.set_num_threads(torch_threads)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    _write_or_check_config(run_dir, config, preset, resume)
    sink = sink if sink is not None else JsonlFileSink(RunLayout(run_dir).metrics)
    envs = _RunEnvs.make(config, preset)
    try:
        try:
            model, counters, resumed = _start(config, preset, envs, RunLayout(run_dir).latest, sink, device, resume,
                                              stop_requested, init_model)
        except StoppedBeforeLearning:
            # Asked to stop while the demonstrations or the DAgger rounds were being made: nothing learned yet and
            # no checkpoint written; a resume starts the run from scratch.
            return TrainResult(run_dir=run_dir, env_steps=0, epochs=0, gradient_steps=0, wall_time_s=0.0,
                               best_success_rate=-1.0, final_success_rate=None, model_path=None, stopped=True)
        switch_learning_rate(model, preset.sac, counters)  # a resumed run that had switched
        if envs.clearance is not None and counters.clearance_switched_at is not None:
            envs.clearance.switch()  # ... and a clearance curriculum that had
        hooks = _hooks(config, preset, run_dir, model, counters, envs, sink, stop_requested, on_progress)
        callbacks = hooks.callbacks()
        callbacks.init_callback(model)  # also when nothing is left to learn (a finished run resumed)
        remaining = _remaining_env_steps(preset, model, counters)
        learn_start = time.perf_counter()
        if remaining > 0 and not _budget_done(counters, preset.budget):
            model.learn(total_timesteps=remaining, callback=callbacks, reset_num_timesteps=not resumed, progress_bar=progress_bar)
        return _finish(run_dir, model, counters, hooks, learn_wall=time.perf_counter() - learn_start)
    finally:
        envs.close()


def _remaining_env_steps(preset: Preset, model, counters) -> int:
    """How many env steps ``model.learn`` is given: what is left of a step budget; for an epoch budget a bound
    the hooks never reach (they stop at the epoch)."""
    budget = preset.budget
    if budget.total_timesteps is not None:
        return max(0, budget.total_timesteps - model.num_timesteps)
    return (budget.epochs - counters.epoch) * preset.env.max_episode_steps + 1


@dataclasses.dataclass
class _RunEnvs:
    """A run's two envs: the training env (wrapped by the clearance and start-spread curricula, the end at a
    press and the demonstration starts where the config asks) and the evaluation env (always the run's own: its clearance,
    the full start spread)."""

    train: gym.Env
    eval: gym.Env
    curriculum: StartSpreadCurriculum | None = None
    demo_starts: DemoStarts | None = None
    clearance: ClearanceSchedule | None = None

    @classmethod
    def make(cls, config: TrainConfig, preset: Preset) -> "_RunEnvs":
        env = make_env(config, preset)
        curriculum = demo_starts = clearance = None
        if config.clearance_mm_start is not None:
            env = clearance = ClearanceSchedule(make_env(config, preset, config.clearance_mm_start), env)
        if config.terminate_on_press:
            env = EndOnPress(env)
        if config.curriculum == "start_spread":
            env = curriculum = StartSpreadCurriculum(env, target=config.initial_offset)
        if config.demo_starts > 0:
            env = demo_starts = DemoStarts(env, share=config.demo_starts, seed=config.seed)
        return cls(train=env, eval=make_env(config, preset), curriculum=curriculum, demo_starts=demo_starts,
                   clearance=clearance)

    def close(self) -> None:
        self.train.close()
        self.eval.close()


def _start(config: TrainConfig, preset: Preset, envs: _RunEnvs, latest: Path, sink: MetricSink, device: str,
           resume: bool, stop_requested: Callable[[], bool] = lambda: False,
           init_model: Path | None = None) -> tuple[SAC, Counters, bool]:
    """The model and counters to learn from: the latest checkpoint's (``resume``), else new ones (a fine-tune's
    from ``init_model``: its source's env steps logged as ``train/init_model_env_steps``); the
    demonstrations made (again), and the curricula put back where the checkpoint left them. Returns
    ``(model, counters, resumed)``; raises ``StoppedBeforeLearning`` if a stop is asked while the oracle's
    episodes are being made."""
    own_buffer = uses_demo_buffer(config)
    trajectories: tuple = ()  # the inserted demonstrations' states, for the demonstration starts
    if resume and (latest / RunLayout.MODEL).exists():
        model, counters = _load_checkpoint(latest, envs.train, device, algorithm_class(config))
        sink.discard_after(counters.env_steps)  # points after the checkpoint come again
        resumed = True
        if own_buffer or envs.demo_starts is not None:
            trajectories = _resumed_demonstrations(model, config, preset, envs, latest, own_buffer, stop_requested)
        if config.dagger_rounds:
            # The labels depend on the policy that visited the states: they are checkpointed, not made again.
            model.attach_labels(_load_labels(latest))
        if init_model is not None and isinstance(model, DemoSAC):
            model.attach_source(load_policy(init_model, model.device).actor)  # not in the checkpoint: its source's again
    else:
        # No checkpoint yet (a first attempt that died before its first one): start from scratch,
        # and drop whatever points that attempt wrote (-1: its demonstration points at env step 0 too).
        if resume:
            sink.discard_after(-1)
        model, counters, resumed = build_model(config, preset, envs.train, device), Counters(), False
        if init_model is not None:
            source_steps = initialise_from(model, init_model, optimizers=config.init_optimizers)
            if isinstance(model, DemoSAC):
                model.attach_source(model.actor)  # the source's actor, before any step: the anchor and the gap
            sink.write([MetricPoint("train/init_model_env_steps", float(source_steps), 0, 0, 0.0)])
        if config.demonstrations:
            stats = _make_demonstrations(model, config, preset, envs.eval, own_buffer, stop_requested=stop_requested)
            trajectories = stats.trajectories
            sink.write([MetricPoint("train/demonstration_env_steps", float(stats.env_steps), 0, 0, 0.0),
                        MetricPoint("train/demonstration_successes", float(stats.successes), 0, 0, 0.0)])
        if config.dagger_rounds:
            sink.write(_dagger(model, config, preset, envs.eval, stop_requested))
    if envs.demo_starts is not None:
        envs.demo_starts.set_trajectories(trajectories)
        if counters.demo_start_k is not None:
            envs.demo_starts.k = counters.demo_start_k  # resumed: where the reverse curriculum was
    if envs.curriculum is not None and counters.curriculum_offset is not None:
        envs.curriculum.offset = counters.curriculum_offset  # resumed: where the curriculum was
    return model, counters, resumed


def _hooks(config: TrainConfig, preset: Preset, run_dir: Path, model: SAC, counters: Counters, envs: _RunEnvs,
           sink: MetricSink, stop_requested: Callable[[], bool],
           on_progress: Callable[[int, int | None, int], None] | None) -> TrainingCallbacks:
    """The callbacks that write metrics, stop the run, evaluate and checkpoint."""
    eval_seed = EVAL_SEED_OFFSET + SEED_STRIDE * config.seed

    def evaluate(m):
        return evaluate_policy_success(m, envs.eval, preset.eval.episodes, eval_seed)

    def save_checkpoint(m, c, best):
        if envs.curriculum is not None:
            c.curriculum_offset = envs.curriculum.offset
        if envs.demo_starts is not None:
            c.demo_start_k = envs.demo_starts.k
        _save_checkpoint(run_dir, m, c, best, envs.demo_starts.trajectories if envs.demo_starts is not None else None)

    state = RunState(sink, counters)

    def extra_metrics() -> dict[str, float]:
        extra = dict(getattr(model, "demo_stats", {}))
        if envs.clearance is not None:
            extra["clearance_mm"] = envs.clearance.clearance_mm  # the training episodes' clearance until now
        return extra

    def after_evaluation(m, c: Counters) -> None:
        switch_learning_rate(m, preset.sac, c)
        if (envs.clearance is not None and c.clearance_switched_at is None
                and state.last_success_rate >= config.clearance_switch_at):
            c.clearance_switched_at = m.num_timesteps
            envs.clearance.switch()

    return TrainingCallbacks(
        state=state,
        episodes=EpisodeMetrics(state, total_timesteps=preset.budget.total_timesteps, total_epochs=preset.budget.epochs,
                                on_progress=on_progress),
        stop=StopOnRequest(state, stop_requested),
        evaluation=PeriodicEvaluation(state, every_epochs=preset.eval.every_epochs, evaluate=evaluate,
                                      save_checkpoint=save_checkpoint, extra_metrics=extra_metrics,
                                      on_evaluated=after_evaluation),
        checkpoints=PeriodicCheckpoint(state, every_epochs=preset.checkpoint_every_epochs, save_checkpoint=save_checkpoint),
    )


def _finish(run_dir: Path, model: SAC, counters: Counters, hooks: TrainingCallbacks, learn_wall: float) -> TrainResult:
    """After ``learn``: the last evaluation (unless stopped), the last checkpoint, the plain model's export."""
    stopped = hooks.state.stopped_by_request
    if not stopped and counters.epoch > counters.last_eval_epoch:
        hooks.evaluation.run()
    # physical, as best_success_rate is (inserted and never past the contact bound): one measure for both
    final_rate = None if stopped else hooks.state.last_physical_success_rate
    hooks.checkpoints.run()  # the end (or the stop) is a checkpoint too: resume continues from here
    model_path = None
    if not stopped:
        model_path = RunLayout(run_dir).model
        export_plain_model(model, model_path)
    return TrainResult(
        run_dir=run_dir, env_steps=model.num_timesteps, epochs=counters.epoch,
        gradient_steps=int(model.gradient_steps_done), wall_time_s=counters.wall_time_s,
        best_success_rate=counters.best_success_rate, final_success_rate=final_rate, model_path=model_path,
        stopped=stopped, learn_wall_time_s=learn_wall,
    )


class CheckpointError(RuntimeError):
    """A checkpoint that exists but cannot be loaded. Retrying cannot help: the run fails with this message."""


class _Discard:
    """A buffer that keeps nothing: a resumed run's policy buffer already holds its demonstrations."""

    def add(self, *args, **kwargs) -> None:
        pass


def _make_demonstrations(model: SAC, config: TrainConfig, preset: Preset, env: gym.Env, own_buffer: bool,
                         resumed: bool = False, stop_requested: Callable[[], bool] = lambda: False):
    """The run's oracle episodes: into their own buffer (attached to the model), else into the policy's (but not
    again on a resume: its checkpointed buffer holds them). Returns their stats and states."""
    if own_buffer:
        buffer = make_demo_buffer(model, config, preset)
        model.attach_demonstrations(buffer)
    else:
        buffer = _Discard() if resumed else model.replay_buffer
    form = STATE_ONLY_ORACLE if config.dagger_rounds else {}  # the labels' oracle form for the demonstrations too
    return add_oracle_demonstrations(model, env, config.demonstrations, config.seed, buffer=buffer,
                                     stop_requested=stop_requested, **form)


def _resumed_demonstrations(model: SAC, config: TrainConfig, preset: Preset, envs: _RunEnvs, latest: Path,
                            own_buffer: bool, stop_requested: Callable[[], bool]) -> tuple:
    """A resumed run's demonstrations: their own buffer and their states as the checkpoint holds them, or, from a
    checkpoint written before it held them, the same seeded oracle episodes made again (minutes for 100). Their
    points at env step 0 were kept either way. Returns the states (those of the episodes that inserted)."""
    buffer_file, states_file = latest / RunLayout.DEMO_BUFFER, latest / RunLayout.DEMO_TRAJECTORIES
    if (buffer_file.exists() or not own_buffer) and (states_file.exists() or envs.demo_starts is None):
        try:
            if own_buffer:
                buffer = make_demo_buffer(model, config, preset)
                replay_buffer.load_filled(buffer, buffer_file)
                model.attach_demonstrations(buffer)
            trajectories = load_trajectories(states_file) if envs.demo_starts is not None else ()
        except Exception as exc:
            raise CheckpointError(f"checkpoint {latest} has unreadable demonstrations ({type(exc).__name__}: {exc}); "
                                  f"delete {latest} to restart the run from scratch") from exc
        return trajectories
    return _make_demonstrations(model, config, preset, envs.eval, own_buffer, resumed=True, stop_requested=stop_requested).trajectories


def _dagger(model: DemoSAC, config: TrainConfig, preset: Preset, env: gym.Env,
            stop_requested: Callable[[], bool] = lambda: False) -> list[MetricPoint]:
    """The BC pretraining, then ``dagger_rounds`` rounds of DAgger (Ross et al. 2011): the clone runs
    ``dagger_episodes`` episodes from the run's demonstration starts after its demonstrations' (its deterministic
    action, the full start spread), the state-only oracle labels every state it visits, and the clone is
    refitted on the demonstrations and all labels so far (``bc_pretrain_steps`` each time). The labels stay
    attached to the model for the cloning term. Returns the rounds' metric points (at env step 0: the rollouts'
    env steps are reported apart, like the demonstrations')."""
    labels = LabelledStates.empty(model.observation_space, int(np.prod(model.action_space.shape)))
    model.attach_labels(labels)
    batch_size = preset.sac.batch_size
    model.demo_stats["bc_pretrain_loss"] = model.pretrain_bc(config.bc_pretrain_steps, batch_size)
    steps = successes = 0
    for round_ in range(config.dagger_rounds):
        first = config.demonstrations + round_ * config.dagger_episodes
        stats = label_rollouts(model, env, config.dagger_episodes, config.seed, first, labels, stop_requested)
        steps += stats.env_steps
        successes += stats.successes
        model.demo_stats["bc_pretrain_loss"] = model.pretrain_bc(config.bc_pretrain_steps, batch_size)
    model.bc_pretrained = True  # train() must not fit the clone once more on the demonstrations
    return [MetricPoint("train/dagger_env_steps", float(steps), 0, 0, 0.0),
            MetricPoint("train/dagger_successes", float(successes), 0, 0, 0.0),  # the clone's own episodes, all rounds
            MetricPoint("train/dagger_last_round_successes", float(stats.successes), 0, 0, 0.0),
            MetricPoint("train/dagger_labelled_states", float(len(labels)), 0, 0, 0.0)]


def _load_labels(latest: Path) -> LabelledStates:
    path = latest / RunLayout.LABELLED_STATES
    try:
        return LabelledStates.load(path)
    except Exception as exc:
        raise CheckpointError(f"checkpoint {latest} has no readable DAgger labels ({type(exc).__name__}: {exc}); "
                              f"delete {latest} to restart the run from scratch") from exc


def load_policy(path: Path | str, device: str | torch.device = "cpu") -> SAC:
    """A saved model without its replay buffer's settings: a checkpoint names a HER buffer, which would need an
    env to load, and a fine-tune's source or a probe's model (worker/training/probe.py) only predicts (its buffer
    is never filled)."""
    return SAC.load(path, device=device,
                    custom_objects={"replay_buffer_class": None, "replay_buffer_kwargs": {}, "buffer_size": 1})


def initialise_from(model: SAC, source: Path | str, optimizers: bool = False) -> int:
    """A fine-tune's start (``init_from_run``): ``model``'s policy (actor, critics and their targets, the input
    statistics where standardised) and entropy coefficient set to those of the saved model at ``source``, which
    must have the same structure (else a ``ValueError`` naming the first difference). Its buffers are not taken;
    its optimisers' state (Adam's step counts and moment estimates) only with ``optimizers`` (``init_optimizers``),
    at ``model``'s own learning rate. Returns the source's env steps (``num_timesteps``)."""
    saved = load_policy(source, model.device)
    ours, theirs = model.policy.state_dict(), saved.policy.state_dict()
    for name in sorted(set(ours) | set(theirs)):
        if name not in ours or name not in theirs or ours[name].shape != theirs[name].shape:
            shapes = [tuple(d[name].shape) if name in d else "absent" for d in (theirs, ours)]
            raise ValueError(f"the model at {source} has another policy structure: {name} is {shapes[0]} there, "
                             f"{shapes[1]} here (a fine-tune needs the same networks and options)")
    model.policy.load_state_dict(theirs)
    if getattr(model, "log_ent_coef", None) is not None and getattr(saved, "log_ent_coef", None) is not None:
        with torch.no_grad():
            model.log_ent_coef.copy_(saved.log_ent_coef.to(model.log_ent_coef.device))
    if optimizers:
        pairs = [(model.actor.optimizer, saved.actor.optimizer), (model.critic.optimizer, saved.critic.optimizer)]
        if getattr(model, "ent_coef_optimizer", None) is not None and getattr(saved, "ent_coef_optimizer", None) is not None:
            pairs.append((model.ent_coef_optimizer, saved.ent_coef_optimizer))
        for ours_opt, theirs_opt in pairs:
            ours_opt.load_state_dict(theirs_opt.state_dict())
            for group in ours_opt.param_groups:  # the source's last rate is not this run's
                group["lr"] = model.lr_schedule(1.0)
    return int(saved.num_timesteps)


def _load_checkpoint(latest: Path, env: gym.Env, device: str, algorithm: type[SAC] = CountingSAC) -> tuple[SAC, Counters]:
    try:
        # force_reset: the saved last observation belongs to the old process's env, so learning starts a fresh episode
        model = algorithm.load(latest / RunLayout.MODEL, env=env, device=device, force_reset=True)
        with warnings.catch_warnings():
            # A stop mid-episode leaves a partial episode in the buffer; HER closes it on load, which is
            # right here: the resumed run starts a new episode.
            warnings.filterwarnings("ignore", message="The last trajectory in the replay buffer will be truncated")
            if (latest / RunLayout.REPLAY_BUFFER).exists():
                replay_buffer.load_filled(model.replay_buffer, latest / RunLayout.REPLAY_BUFFER)
                model.replay_buffer.truncate_last_trajectory()
            else:  # a checkpoint written before replay_buffer.npz: SB3's pickle of the whole buffer
                model.load_replay_buffer(latest / RunLayout.LEGACY_REPLAY_BUFFER, truncate_last_traj=True)
        counters = Counters.load(latest / RunLayout.COUNTERS)
    except Exception as exc:  # zip, pickle, JSON and shape errors all mean the same thing here
        raise CheckpointError(
            f"checkpoint {latest} cannot be loaded ({type(exc).__name__}: {exc}); "
            f"delete {latest} to restart the run from scratch"
        ) from exc
    model.gradient_steps_done = counters.gradient_steps  # also for a checkpoint saved before the attribute existed
    return model, counters


def _budget_done(counters: Counters, budget) -> bool:
    return budget.epochs is not None and counters.epoch >= budget.epochs


def export_plain_model(model: SAC, path: Path) -> None:
    """Save ``model`` so that plain ``SAC.load(path)`` works without an env or this project.

    A HER model refuses to load without an env (its buffer needs one), so the export names no replay
    buffer class and a one-transition buffer; the networks and every other setting are the trained ones.
    """
    saved = (model.replay_buffer_class, model.replay_buffer_kwargs, model.buffer_size)
    try:
        model.replay_buffer_class, model.replay_buffer_kwargs, model.buffer_size = None, {}, 1
        tmp = path.with_name(path.name + ".tmp.zip")
        try:
            model.save(tmp)
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)  # a failed write (a full disk) leaves nothing half-written
            raise
    finally:
        model.replay_buffer_class, model.replay_buffer_kwargs, model.buffer_size = saved


def _save_checkpoint(run_dir: Path, model: SAC, counters: Counters, best: bool, demo_trajectories=None) -> None:
    """Write a checkpoint beside the current one, then swap it in: a crash mid-write leaves the old one whole, and
    a write that fails (a full disk) removes what it had written. The latest one also holds what a resume needs
    to go on without making the demonstrations again: their own buffer and the states the demonstration starts
    start from (``demo_trajectories``), where the run has them."""
    layout = RunLayout(run_dir)
    root = layout.checkpoints
    root.mkdir(parents=True, exist_ok=True)
    if best:  # two files replaced one by one: the folder stays readable for an evaluation of a running run
        folder = layout.best
        folder.mkdir(exist_ok=True)
        model_tmp, counters_tmp = folder / f"{layout.MODEL}.tmp.zip", folder / f"{layout.COUNTERS}.tmp"
        try:
            model.save(model_tmp)
            counters.save(counters_tmp)
            os.replace(model_tmp, folder / layout.MODEL)
            os.replace(counters_tmp, folder / layout.COUNTERS)
        except BaseException:
            model_tmp.unlink(missing_ok=True)
            counters_tmp.unlink(missing_ok=True)
            raise
        return
    latest = layout.latest
    tmp, old = latest.with_name(latest.name + ".tmp"), latest.with_name(latest.name + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir()
        model.save(tmp / layout.MODEL)
        replay_buffer.save_filled(model.replay_buffer, tmp / layout.REPLAY_BUFFER)
        if getattr(model, "labels", None) is not None:
            model.labels.save(tmp / layout.LABELLED_STATES)
        if getattr(model, "demo_buffer", None) is not None:
            replay_buffer.save_filled(model.demo_buffer, tmp / layout.DEMO_BUFFER)
        if demo_trajectories is not None:
            save_trajectories(demo_trajectories, tmp / layout.DEMO_TRAJECTORIES)
        counters.save(tmp / layout.COUNTERS)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    shutil.rmtree(old, ignore_errors=True)
    if latest.exists():
        os.replace(latest, old)
    os.replace(tmp, latest)
    shutil.rmtree(old, ignore_errors=True)


def _write_or_check_config(run_dir: Path, config: TrainConfig, preset: Preset, resume: bool) -> None:
    path = RunLayout(run_dir).config
    record = {"config": config.model_dump(), "preset": preset.model_dump()}
    if path.exists():
        existing = json.loads(path.read_text())
        # Read the stored config through today's models, so that a field added since (with its default, e.g.
        # joint_target or demonstrations) does not make a run started before it look like another run.
        try:
            stored = {"config": TrainConfig.model_validate(existing["config"]).model_dump(),
                      "preset": Preset.model_validate(existing["preset"]).model_dump()}
        except ValueError:
            stored = existing
        if stored["config"] != record["config"] or stored["preset"] != record["preset"]:
            raise ValueError(f"run directory {run_dir} holds a run with another config; use a new directory")
        if not resume:
            raise ValueError(f"run directory {run_dir} already holds a run; resume it or use a new directory")
        return
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(json.dumps(record, indent=1))
        os.replace(tmp, path)  # never half a config: a later attempt reads it to check the run
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
