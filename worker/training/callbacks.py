"""The hooks into SB3 training, a list of small callbacks sharing one ``RunState``: episode metrics and
progress, the stop request, evaluation, checkpoints.

Counting: an *epoch* is one finished training episode (the paper: one episode, then its gradient steps).
Evaluation and checkpoints are scheduled in epochs and happen at the start of the next rollout, i.e. after
the gradient steps that follow the episode, when the replay buffer already holds the whole episode (SB3 calls
``_on_step`` before it stores the step's transition).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from worker.training.sinks import MetricPoint, MetricSink


@dataclasses.dataclass
class Counters:
    """What a checkpoint needs beyond SB3's own state to continue the schedule."""

    epoch: int = 0
    env_steps: int = 0
    gradient_steps: int = 0
    wall_time_s: float = 0.0
    best_success_rate: float = -1.0
    last_eval_epoch: int = 0
    last_checkpoint_epoch: int = 0
    curriculum_offset: float | None = None  # the start spread of a curriculum run (worker.training.curriculum)
    demo_start_k: int | None = None  # steps before insertion of a demo_starts run's starts (worker.training.demo_starts)
    clearance_switched_at: int | None = None  # env steps at which a clearance curriculum moved to the run's clearance

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(dataclasses.asdict(self), indent=1))

    @classmethod
    def load(cls, path: Path) -> Counters:
        return cls(**json.loads(path.read_text()))


class RunState:
    """What a run's callbacks share: its counters, its metric sink, its wall clock (continued across
    resumes), and how the learning ended (a stop request; the last evaluation's success)."""

    def __init__(self, sink: MetricSink, counters: Counters) -> None:
        self.sink, self.counters = sink, counters
        self._start, self._wall_offset = time.monotonic(), counters.wall_time_s
        self.stopped_by_request = False
        # The last evaluation's: inserted (what the clearance curriculum switches on), and physical (the success
        # that counts: the best model's choice, and the run's final success).
        self.last_success_rate: float | None = None
        self.last_physical_success_rate: float | None = None

    def wall_time(self) -> float:
        return self._wall_offset + time.monotonic() - self._start

    def point(self, model, name: str, value: float) -> MetricPoint:
        return MetricPoint(name, float(value), model.num_timesteps, self.counters.epoch, round(self.wall_time(), 3))

    def sync(self, model) -> None:
        c = self.counters
        c.env_steps = model.num_timesteps
        c.gradient_steps = int(model.gradient_steps_done)
        c.wall_time_s = self.wall_time()


class EpisodeMetrics(BaseCallback):
    """Every finished training episode (of any of the vec env's envs) is an epoch: its metrics, the progress
    report (``on_progress(env_steps, total, epoch)``), and the end of an epoch budget."""

    def __init__(self, state: RunState, *, total_timesteps: int | None, total_epochs: int | None,
                 on_progress: Callable[[int, int | None, int], None] | None = None) -> None:
        super().__init__(verbose=0)
        self.state, self.total_timesteps, self.total_epochs, self.on_progress = state, total_timesteps, total_epochs, on_progress
        self._lengths: np.ndarray | None = None

    def _on_step(self) -> bool:
        dones = np.asarray(self.locals["dones"], dtype=bool)
        if self._lengths is None:
            self._lengths = np.zeros(len(dones), dtype=int)
        self._lengths += 1
        for i in np.flatnonzero(dones):
            self._episode_end(self.locals["infos"][i], int(self._lengths[i]))
            self._lengths[i] = 0
        return not (self.total_epochs is not None and self.state.counters.epoch >= self.total_epochs)

    def _episode_end(self, info: dict, length: int) -> None:
        state = self.state
        state.counters.epoch += 1
        point = lambda name, value: state.point(self.model, name, value)  # noqa: E731
        points = [point("train/episode_success", float(info.get("is_success", False))), point("train/episode_length", length)]
        if "goal_distance_mm" in info:  # how close the episode ended: progress before the first success
            points.append(point("train/final_goal_distance_mm", info["goal_distance_mm"]))
        if "curriculum_initial_offset" in info:
            points.append(point("train/curriculum_initial_offset", info["curriculum_initial_offset"]))
        if "pressed" in info:  # terminate_on_press: whether the episode ended at a press (it ends inserted, not physical)
            points.append(point("train/episode_pressed", float(info["pressed"])))
        if "demo_start_k" in info:
            points += [point("train/demo_start_k", info["demo_start_k"]), point("train/demo_start", float(info["demo_start"]))]
        entropy = getattr(self.model, "last_policy_entropy", None)  # the demonstration-aware SAC's, once it has trained
        if entropy is not None:
            points.append(point("train/policy_entropy", entropy))
        gap = getattr(self.model, "last_source_action_gap", None)  # a fine-tune's, once its actor has learned
        if gap is not None:
            points.append(point("train/source_action_gap", gap))
        state.sink.write(points)
        if self.on_progress is not None:
            self.on_progress(self.num_timesteps, self.total_timesteps, state.counters.epoch)


class StopOnRequest(BaseCallback):
    """Ends the learning at the first step where ``stop_requested()`` says so (a warm stop, a cancel)."""

    def __init__(self, state: RunState, stop_requested: Callable[[], bool]) -> None:
        super().__init__(verbose=0)
        self.state, self.stop_requested = state, stop_requested

    def _on_step(self) -> bool:
        if self.stop_requested():
            self.state.stopped_by_request = True
            return False
        return True


class _EveryEpochs(BaseCallback):
    """Calls ``run()`` at a rollout's start once ``every_epochs`` epochs have passed since the epoch the
    counters' ``last_epoch_field`` holds (``run()`` sets it)."""

    last_epoch_field: str

    def __init__(self, state: RunState, every_epochs: int) -> None:
        super().__init__(verbose=0)
        self.state, self.every = state, every_epochs

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        c = self.state.counters
        if c.epoch > 0 and c.epoch - getattr(c, self.last_epoch_field) >= self.every:
            self.run()

    def run(self) -> None:
        raise NotImplementedError


class PeriodicEvaluation(_EveryEpochs):
    """Every ``every_epochs`` epochs (at the next rollout's start, after the episode's gradient steps):
    ``evaluate(model) -> EvalOutcome``, its metrics with ``extra_metrics()``'s, and the best checkpoint
    (``save_checkpoint(model, counters, best=True)``) when it beat the last best; then ``on_evaluated(model,
    counters)`` (the learning-rate switch, the clearance curriculum's)."""

    last_epoch_field = "last_eval_epoch"

    def __init__(self, state: RunState, *, every_epochs: int, evaluate: Callable, save_checkpoint: Callable,
                 extra_metrics: Callable[[], dict[str, float]] | None = None,
                 on_evaluated: Callable[[Any, Counters], None] | None = None) -> None:
        super().__init__(state, every_epochs)
        self.evaluate, self.save_checkpoint, self.extra_metrics = evaluate, save_checkpoint, extra_metrics
        self.on_evaluated = on_evaluated

    def run(self) -> None:
        state, c = self.state, self.state.counters
        outcome: EvalOutcome = self.evaluate(self.model)
        state.last_success_rate = outcome.success_rate
        state.last_physical_success_rate = outcome.physical_success_rate
        c.last_eval_epoch = c.epoch
        state.sync(self.model)
        extra = self.extra_metrics() if self.extra_metrics else {}
        state.sink.write([
            state.point(self.model, "eval/success_rate", outcome.success_rate),
            state.point(self.model, "eval/physical_success_rate", outcome.physical_success_rate),
            state.point(self.model, "eval/max_penetration_mm", outcome.max_penetration_mm),
            state.point(self.model, "eval/mean_episode_length", outcome.mean_episode_length),
            state.point(self.model, "train/gradient_steps", c.gradient_steps),
            # the rate of the last gradient phase (constant, annealed or switched: ``learning_rate_final_at``)
            state.point(self.model, "train/learning_rate", float(self.model.actor.optimizer.param_groups[0]["lr"])),
            # what the demonstration terms did over the last training phase (DemoSAC.demo_stats)
            *(state.point(self.model, f"train/{k}", v) for k, v in extra.items()),
        ])
        # The best checkpoint is the best by the success that counts: inserted, held and physical. A run that
        # never inserted in an evaluation has none (an evaluation of its "best" uses its final model instead).
        if outcome.physical_success_rate > max(c.best_success_rate, 0.0):
            c.best_success_rate = outcome.physical_success_rate
            self.save_checkpoint(self.model, c, best=True)
        if self.on_evaluated is not None:
            self.on_evaluated(self.model, c)


class PeriodicCheckpoint(_EveryEpochs):
    """Every ``every_epochs`` epochs (at the next rollout's start, after the evaluation if one is due):
    ``save_checkpoint(model, counters, best=False)``; at the training's end the counters and the sink made
    current."""

    last_epoch_field = "last_checkpoint_epoch"

    def __init__(self, state: RunState, *, every_epochs: int, save_checkpoint: Callable) -> None:
        super().__init__(state, every_epochs)
        self.save_checkpoint = save_checkpoint

    def run(self) -> None:
        # Points up to the checkpoint must be stored before it is: a resumed run drops the points after its
        # checkpoint and makes them again, so a point still buffered in the sink at a crash would be lost.
        self.state.sink.flush()
        self.state.counters.last_checkpoint_epoch = self.state.counters.epoch
        self.state.sync(self.model)
        self.save_checkpoint(self.model, self.state.counters, best=False)

    def _on_training_end(self) -> None:
        self.state.sync(self.model)
        self.state.sink.flush()


@dataclasses.dataclass
class TrainingCallbacks:
    """A run's callbacks, in the order SB3 calls them (``callbacks()``): episode metrics, the stop request,
    the evaluation, then the checkpoint; the evaluation and the checkpoint also run once more after ``learn``."""

    state: RunState
    episodes: EpisodeMetrics
    stop: StopOnRequest
    evaluation: PeriodicEvaluation
    checkpoints: PeriodicCheckpoint

    def callbacks(self) -> CallbackList:
        return CallbackList([self.episodes, self.stop, self.evaluation, self.checkpoints])


@dataclasses.dataclass(frozen=True)
class EvalOutcome:
    """One training-time evaluation. ``success_rate``: inserted at the episode's last step;
    ``physical_success_rate``: that, and no contact deeper than the task allows while inserted
    (``info["is_physical_success"]``); ``max_penetration_mm``: the deepest contact of any episode."""

    success_rate: float
    mean_episode_length: float
    physical_success_rate: float
    max_penetration_mm: float


def evaluate_policy_success(model, env, episodes: int, seed: int) -> EvalOutcome:
    """Success rates and mean episode length over ``episodes`` episodes with deterministic actions, on ``env``
    (a separate env, seeded per evaluation)."""
    successes, physical, penetrations, lengths = [], [], [], []
    for episode in range(episodes):
        obs, info = env.reset(seed=seed + episode)
        terminated = truncated = False
        steps = 0
        while not (terminated or truncated):
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
        successes.append(bool(info["is_success"]))
        physical.append(bool(info["is_physical_success"]))
        penetrations.append(float(info["max_penetration_mm"]))
        lengths.append(steps)
    return EvalOutcome(
        success_rate=float(np.mean(successes)), mean_episode_length=float(np.mean(lengths)),
        physical_success_rate=float(np.mean(physical)), max_penetration_mm=float(np.max(penetrations)),
    )
