"""The hooks into SB3 training, as callbacks: metrics, evaluation, checkpoints, progress and stopping.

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
from typing import Callable

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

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

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(dataclasses.asdict(self), indent=1))

    @classmethod
    def load(cls, path: Path) -> Counters:
        return cls(**json.loads(path.read_text()))


class TrainingHooks(BaseCallback):
    """One callback for all hooks, so their order is fixed and they share the counters.

    ``evaluate(model) -> EvalOutcome``; ``save_checkpoint(model, counters, best)``;
    ``stop_requested()`` is asked every step; ``on_progress(env_steps, total)`` after every episode.
    """

    def __init__(
        self,
        *,
        sink: MetricSink,
        counters: Counters,
        total_timesteps: int | None,
        total_epochs: int | None,
        eval_every_epochs: int,
        checkpoint_every_epochs: int,
        evaluate: Callable,
        save_checkpoint: Callable,
        stop_requested: Callable[[], bool],
        on_progress: Callable[[int, int | None, int], None] | None = None,
        extra_metrics: Callable[[], dict[str, float]] | None = None,
    ) -> None:
        super().__init__(verbose=0)
        self.sink = sink
        self.counters = counters
        self.total_timesteps = total_timesteps
        self.total_epochs = total_epochs
        self.eval_every = eval_every_epochs
        self.checkpoint_every = checkpoint_every_epochs
        self.evaluate = evaluate
        self.save_checkpoint = save_checkpoint
        self.stop_requested = stop_requested
        self.on_progress = on_progress
        self.extra_metrics = extra_metrics
        self._start = time.monotonic()
        self._wall_offset = counters.wall_time_s
        self._episode_length = 0
        self.stopped_by_request = False
        self.last_success_rate: float | None = None

    def wall_time(self) -> float:
        return self._wall_offset + time.monotonic() - self._start

    def _point(self, name: str, value: float) -> MetricPoint:
        return MetricPoint(name, float(value), self.model.num_timesteps, self.counters.epoch, round(self.wall_time(), 3))

    def _sync_counters(self) -> None:
        c = self.counters
        c.env_steps = self.model.num_timesteps
        c.gradient_steps = int(self.model.gradient_steps_done)
        c.wall_time_s = self.wall_time()

    def _on_step(self) -> bool:
        self._episode_length += 1
        done = bool(self.locals["dones"][0])
        if done:
            info = self.locals["infos"][0]
            self.counters.epoch += 1
            points = [
                self._point("train/episode_success", float(info.get("is_success", False))),
                self._point("train/episode_length", self._episode_length),
            ]
            if "goal_distance_mm" in info:  # how close the episode ended: progress before the first success
                points.append(self._point("train/final_goal_distance_mm", info["goal_distance_mm"]))
            if "curriculum_initial_offset" in info:
                points.append(self._point("train/curriculum_initial_offset", info["curriculum_initial_offset"]))
            if "demo_start_k" in info:
                points.append(self._point("train/demo_start_k", info["demo_start_k"]))
                points.append(self._point("train/demo_start", float(info["demo_start"])))
            self.sink.write(points)
            self._episode_length = 0
            if self.on_progress is not None:
                self.on_progress(self.num_timesteps, self.total_timesteps, self.counters.epoch)
            if self.total_epochs is not None and self.counters.epoch >= self.total_epochs:
                return False
        if self.stop_requested():
            self.stopped_by_request = True
            return False
        return True

    def _on_rollout_start(self) -> None:
        c = self.counters
        if c.epoch == 0:
            return
        if c.epoch - c.last_eval_epoch >= self.eval_every:
            self.run_evaluation()
        if c.epoch - c.last_checkpoint_epoch >= self.checkpoint_every:
            self.checkpoint()

    def run_evaluation(self) -> None:
        c = self.counters
        outcome: EvalOutcome = self.evaluate(self.model)
        self.last_success_rate = outcome.success_rate
        c.last_eval_epoch = c.epoch
        self._sync_counters()
        self.sink.write(
            [
                self._point("eval/success_rate", outcome.success_rate),
                self._point("eval/physical_success_rate", outcome.physical_success_rate),
                self._point("eval/max_penetration_mm", outcome.max_penetration_mm),
                self._point("eval/mean_episode_length", outcome.mean_episode_length),
                self._point("train/gradient_steps", c.gradient_steps),
                # what the demonstration terms did over the last training phase (DemoSAC.demo_stats)
                *(self._point(f"train/{k}", v) for k, v in (self.extra_metrics() if self.extra_metrics else {}).items()),
            ]
        )
        # The best checkpoint is the best by the success that counts: inserted, held and physical. A run that
        # never inserted in an evaluation has none (an evaluation of its "best" uses its final model instead).
        if outcome.physical_success_rate > max(c.best_success_rate, 0.0):
            c.best_success_rate = outcome.physical_success_rate
            self.save_checkpoint(self.model, c, best=True)

    def checkpoint(self) -> None:
        # Points up to the checkpoint must be stored before it is: a resumed run drops the points after its
        # checkpoint and makes them again, so a point still buffered in the sink at a crash would be lost.
        self.sink.flush()
        self.counters.last_checkpoint_epoch = self.counters.epoch
        self._sync_counters()
        self.save_checkpoint(self.model, self.counters, best=False)

    def _on_training_end(self) -> None:
        self._sync_counters()
        self.sink.flush()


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
