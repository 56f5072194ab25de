"""Demonstrations of the scripted oracle put into the replay buffer before training (a training option).

After DDPGfD (Vecerik et al., 2017; cited by the paper for sparse-reward insertion with demonstrations): the
oracle (``envs.oracle.InsertionOracle``, privileged state) drives the run's own env and action space for a
number of episodes, and each transition goes into the run's HER replay buffer exactly as a policy step would
(HER relabels them too). Nothing else changes: no behaviour-cloning loss, no separate buffer, no priorities.
The demonstrations' env steps are simulated but not the run's: they are reported apart
(``DemonstrationStats``), never counted in ``env_steps``.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np

from envs.oracle import InsertionOracle

DEMO_SEED_OFFSET = 2_000_000  # demonstration starts never coincide with training or evaluation starts


@dataclasses.dataclass(frozen=True)
class DemonstrationStats:
    episodes: int
    env_steps: int
    successes: int  # episodes that ended inserted


def _batched(obs: dict) -> dict:
    return {k: np.asarray(v)[None] for k, v in obs.items()}


def add_oracle_demonstrations(model, env: gym.Env, episodes: int, seed: int) -> DemonstrationStats:
    """Run ``episodes`` oracle episodes on ``env`` (the run's env options and episode limit) and add every
    transition to ``model.replay_buffer``. Seeds ``DEMO_SEED_OFFSET + 1000 * seed + i``."""
    steps = successes = 0
    for episode in range(episodes):
        obs, _ = env.reset(seed=DEMO_SEED_OFFSET + 1000 * seed + episode)
        oracle = InsertionOracle(env)
        oracle.reset()
        done = False
        while not done:
            action = oracle.act()
            next_obs, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            # As SB3 stores a policy step: the action in [-1, 1] (SAC's scaled action is the action itself
            # for this env's [-1, 1] box), a time-limit end marked so that it is not a terminal state.
            infos = [{**info, "TimeLimit.truncated": bool(truncated and not terminated)}]
            model.replay_buffer.add(
                _batched(obs), _batched(next_obs), np.asarray(action, dtype=np.float32)[None],
                np.array([reward], dtype=np.float32), np.array([done]), infos,
            )
            obs = next_obs
            steps += 1
        successes += bool(info["is_success"])
    return DemonstrationStats(episodes=episodes, env_steps=steps, successes=successes)
