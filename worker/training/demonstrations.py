"""Demonstrations of the scripted oracle put into the replay buffer before training (a training option).

After DDPGfD (Vecerik et al., 2017; cited by the paper for sparse-reward insertion with demonstrations): the
oracle (``envs.oracle.InsertionOracle``, privileged state) drives the run's own env and action space for a
number of episodes, and each transition goes into the run's HER replay buffer exactly as a policy step would
(HER relabels them too). By default they go into the run's own buffer and nothing else changes; the
demonstration recipe (``worker.training.demo_sac``) puts them into a buffer of their own instead and keeps
each successful episode's states for starts (``worker.training.demo_starts``).
The demonstrations' env steps are simulated but not the run's: they are reported apart
(``DemonstrationStats``), never counted in ``env_steps``.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np

from envs.oracle import InsertionOracle
from jobs.seeds import DEMO_SEED_OFFSET, SEED_STRIDE



@dataclasses.dataclass(frozen=True)
class DemonstrationStats:
    episodes: int
    env_steps: int
    successes: int  # episodes that ended inserted
    # per episode that ended inserted: its joint states before each step (steps x 2 arms x 7, q and qd) and the
    # step at which it first inserted
    trajectories: tuple = ()


@dataclasses.dataclass(frozen=True)
class DemoTrajectory:
    q: np.ndarray  # (steps, 2, 7) rad: both arms before each step, peg arm first
    qd: np.ndarray  # (steps, 2, 7) rad/s
    first_success_step: int  # index of the step after which the peg was first inserted


def _batched(obs: dict) -> dict:
    return {k: np.asarray(v)[None] for k, v in obs.items()}


def add_oracle_demonstrations(model, env: gym.Env, episodes: int, seed: int, buffer=None, meeting: str = "start",
                              joint_lead: str = "rate", noise: float = 0.0, insertion: str = "latch",
                              oracle_class: type[InsertionOracle] = InsertionOracle) -> DemonstrationStats:
    """Run ``episodes`` oracle episodes on ``env`` (the run's env options and episode limit) and add every
    transition to ``buffer`` (default ``model.replay_buffer``). Seeds ``DEMO_SEED_OFFSET + 1000 * seed + i``:
    starts never used for training, evaluation or the choice of the best model. ``noise > 0``: every executed
    action is the oracle's plus Gaussian noise of that standard deviation (clipped to [-1, 1]; DART, Laskey et
    al. 2017), so the demonstrations also visit states off the oracle's own path, where its next actions show
    how it corrects; the transition stores the executed action. ``oracle_class``: a subclass that labels
    another action form (a probe's, scripts/bc_ceiling.py ``--joint-action cartesian``)."""
    buffer = model.replay_buffer if buffer is None else buffer
    steps = successes = 0
    trajectories = []
    for episode in range(episodes):
        rng = np.random.default_rng([seed, episode, 11])
        obs, _ = env.reset(seed=DEMO_SEED_OFFSET + SEED_STRIDE * seed + episode)
        oracle = oracle_class(env, meeting=meeting, joint_lead=joint_lead, insertion=insertion)
        oracle.reset()
        done = False
        qs, qds, first_success = [], [], None
        while not done:
            state = env.unwrapped.joint_state()
            qs.append(state["q"])
            qds.append(state["qd"])
            action = oracle.act()
            if noise > 0.0:
                action = np.clip(action + rng.normal(0.0, noise, size=action.shape), -1.0, 1.0).astype(np.float32)
            next_obs, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            # As SB3 stores a policy step: the action in [-1, 1] (SAC's scaled action is the action itself
            # for this env's [-1, 1] box), a time-limit end marked so that it is not a terminal state.
            infos = [{**info, "TimeLimit.truncated": bool(truncated and not terminated)}]
            buffer.add(
                _batched(obs), _batched(next_obs), np.asarray(action, dtype=np.float32)[None],
                np.array([reward], dtype=np.float32), np.array([done]), infos,
            )
            obs = next_obs
            if first_success is None and info["is_success"]:
                first_success = len(qs) - 1
            steps += 1
        if info["is_success"]:
            successes += 1
            trajectories.append(DemoTrajectory(np.array(qs), np.array(qds), int(first_success)))
    return DemonstrationStats(episodes=episodes, env_steps=steps, successes=successes, trajectories=tuple(trajectories))
