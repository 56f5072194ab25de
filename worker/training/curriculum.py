"""A sampling-based curriculum over the start spread (a training option, off by default).

After IndustReal (Tang et al., 2023): training starts from a narrow spread of start poses and widens it as
the training success rate rises (narrowing it again when the rate falls), up to the run's ``initial_offset``.
Only training episodes are affected: evaluation always samples the run's own, full spread.

Rule: the spread (``initial_offset`` of the env, a fraction of each joint's home value) starts at ``START``;
after every ``WINDOW`` training episodes at the current spread, it grows by ``STEP`` if at least
``RAISE_ABOVE`` of them ended inserted, and shrinks by ``STEP`` if at most ``LOWER_BELOW`` did (never below
``START`` nor above the target). The spread in use is in every training episode's info
(``curriculum_initial_offset``; the metric ``train/curriculum_initial_offset``) and in checkpoints.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

START = 0.01
STEP = 0.01
WINDOW = 20
RAISE_ABOVE = 0.5
LOWER_BELOW = 0.1


class SuccessWindow:
    """Successes counted over windows of ``size`` episodes: ``record`` returns the window's success rate when it
    fills (and starts the next window), else ``None``. Shared by the start-spread and demonstration-start
    curricula."""

    def __init__(self, size: int = WINDOW) -> None:
        self.size = size
        self._window: list[bool] = []

    def record(self, success: bool) -> float | None:
        self._window.append(success)
        if len(self._window) < self.size:
            return None
        rate = sum(self._window) / len(self._window)
        self._window = []
        return rate


class StartSpreadCurriculum(gym.Wrapper):
    def __init__(self, env: gym.Env, target: float, offset: float | None = None) -> None:
        super().__init__(env)
        self.target = float(target)
        self.offset = min(self.target, START if offset is None else float(offset))
        self._window = SuccessWindow()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        return self.env.reset(seed=seed, options={**(options or {}), "initial_offset": self.offset})

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = {**info, "curriculum_initial_offset": self.offset}
        if terminated or truncated:
            self._record(bool(info["is_success"]))
        return obs, reward, terminated, truncated, info

    def _record(self, success: bool) -> None:
        rate = self._window.record(success)
        if rate is None:
            return
        if rate >= RAISE_ABOVE:
            self.offset = min(self.target, round(self.offset + STEP, 6))
        elif rate <= LOWER_BELOW:
            self.offset = max(min(START, self.target), round(self.offset - STEP, 6))


class ClearanceSchedule(gym.Wrapper):
    """A clearance curriculum (the run option ``clearance_mm_start``): training episodes in a wider hole (``start``,
    an env of its own) until ``switch()``, then in the run's own (``target``), from the next reset on. The
    evaluations are never this env's: they stay at the run's clearance throughout. Both envs share the spaces
    and the stateless reward, so the policy, the buffers and HER's relabelling carry over the switch (with
    ``physical_reward``, HER relabels with the current env's bound, half its clearance: after the switch the
    wide hole's deeper contacts earn nothing either)."""

    def __init__(self, start: gym.Env, target: gym.Env, switched: bool = False) -> None:
        super().__init__(start)
        self._start, self._target = start, target
        self._pending = False
        if switched:
            self.switch()

    @property
    def clearance_mm(self) -> float:
        """The clearance of the episodes now being trained on."""
        return self.env.unwrapped.config.clearance_mm

    @property
    def switched(self) -> bool:
        """Whether ``switch()`` was called (its episodes at the run's clearance begin, or began, at a reset)."""
        return self._pending or self.env is self._target

    def switch(self) -> None:
        """Train at the run's clearance from the next episode on (the one in progress ends where it began)."""
        self._pending = True

    def reset(self, **kwargs):
        if self._pending:
            self.env, self._pending = self._target, False
            if kwargs.get("seed") is None:  # the run's env was seeded, this one never: seed it from that one's stream
                kwargs["seed"] = int(self._start.unwrapped.np_random.integers(2**31 - 1))
        return self.env.reset(**kwargs)

    def close(self) -> None:
        self._start.close()
        self._target.close()


class EndOnPress(gym.Wrapper):
    """``terminate_on_press`` (a run option): a training episode ends at the first step that is inserted with a
    contact at or past the physical bound (``info["penetration_mm"]`` >= half the clearance of the env in use),
    the step at which the evaluation's rule makes the episode's physical success impossible. With
    ``physical_reward`` that step's reward is 0 and, terminal, it bootstraps nothing: the press costs the whole
    value of the inserted state it came from, where a stateless per-step reward costs one step of it (a press
    that lets go again is paid as a gentle insertion from the next step on). Every step's info says whether it
    ended the episode so (``pressed``). Only training episodes: evaluations and demonstrations run to the end."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        bound_mm = 1000.0 * self.env.unwrapped.task.max_physical_penetration_m  # the env in use (a curriculum's)
        pressed = bool(info["is_success"]) and float(info["penetration_mm"]) >= bound_mm
        return obs, reward, terminated or pressed, truncated, {**info, "pressed": pressed}
