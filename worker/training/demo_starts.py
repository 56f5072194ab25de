"""Training episodes started from demonstration states, ``k`` steps before the demonstration inserted, ``k``
growing as the policy succeeds from there (a reverse curriculum: Florensa et al. 2017; Salimans and Chen 2018).

A fraction ``share`` of training episodes (the option ``demo_starts``) picks a successful demonstration at
random and starts at its joint state ``max(0, t* - k)`` policy steps into it (``t*``: the step it first
inserted; the env's ``reset(options={"start_state": ...})``); the others start from the run's own start
distribution. After every ``WINDOW`` episodes from demonstration starts, ``k`` grows by ``STEP`` if at least
``RAISE_ABOVE`` of them ended inserted and shrinks by ``STEP`` if at most ``LOWER_BELOW`` did (never below
``K_START``). Once ``k`` reaches a demonstration's length its starts are its first state: the paper's
distribution, seen from a demonstration's seed. Evaluation never uses this wrapper. ``k`` is in every training
episode's info (``demo_start_k``, the metric ``train/demo_start_k``) and in checkpoints.
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np

from worker.training.curriculum import WINDOW, SuccessWindow

K_START = 10
STEP = 10
RAISE_ABOVE = 0.5
LOWER_BELOW = 0.1


class DemoStarts(gym.Wrapper):
    """``trajectories``: ``worker.training.demonstrations.DemoTrajectory`` of the episodes that inserted (set
    later with ``set_trajectories`` where the demonstrations are made after the env); none: every start is the
    run's own."""

    def __init__(self, env: gym.Env, share: float, seed: int, trajectories: Sequence = (), k: int | None = None) -> None:
        super().__init__(env)
        self.trajectories = list(trajectories)
        self.share = float(share)
        self.k = K_START if k is None else int(k)
        self._rng = np.random.default_rng(seed)
        self._window = SuccessWindow(WINDOW)
        self._from_demo = False

    def set_trajectories(self, trajectories: Sequence) -> None:
        self.trajectories = list(trajectories)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._from_demo = bool(self.trajectories) and bool(self._rng.random() < self.share)
        if not self._from_demo:
            return self.env.reset(seed=seed, options=options)
        traj = self.trajectories[int(self._rng.integers(len(self.trajectories)))]
        t = max(0, traj.first_success_step - self.k)
        return self.env.reset(seed=seed, options={**(options or {}), "start_state": {"q": traj.q[t], "qd": traj.qd[t]}})

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = {**info, "demo_start_k": self.k, "demo_start": self._from_demo}
        if (terminated or truncated) and self._from_demo:
            self._record(bool(info["is_success"]))
        return obs, reward, terminated, truncated, info

    def _record(self, success: bool) -> None:
        rate = self._window.record(success)
        if rate is None:
            return
        longest = max(t.first_success_step for t in self.trajectories)
        if rate >= RAISE_ABOVE:
            self.k = min(longest, self.k + STEP)
        elif rate <= LOWER_BELOW:
            self.k = max(K_START, self.k - STEP)
