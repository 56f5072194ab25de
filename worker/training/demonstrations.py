"""Demonstrations of the scripted oracle put into the replay buffer before training (a training option).

After DDPGfD (Vecerik et al., 2017; cited by the paper for sparse-reward insertion with demonstrations): the
oracle (``envs.oracle.InsertionOracle``, privileged state) drives the run's own env and action space for a
number of episodes, and each transition goes into the run's HER replay buffer exactly as a policy step would
(HER relabels them too). By default they go into the run's own buffer and nothing else changes; the
demonstration recipe (``worker.training.demo_sac``) puts them into a buffer of their own instead and keeps
each successful episode's states for starts (``worker.training.demo_starts``). With ``dagger_rounds`` the
oracle also labels the states the run's own cloned policy visits (``label_rollouts``; DAgger, Ross et al. 2011).
The demonstrations' env steps are simulated but not the run's: they are reported apart
(``DemonstrationStats``), never counted in ``env_steps``.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Callable, Sequence

import gymnasium as gym
import numpy as np

from envs.oracle import InsertionOracle
from jobs.seeds import DEMO_SEED_OFFSET, SEED_STRIDE
from worker.training.policy import FastPolicy

# The oracle's form whose action is a function of the state alone (envs.oracle: the home meeting pose, the smooth
# insertion rule): the only form that can label a state it did not reach itself. Runs with DAgger rounds make
# their demonstrations with it too, so that the demonstrations and the labels follow one rule.
STATE_ONLY_ORACLE = {"meeting": "home", "insertion": "smooth"}


class StoppedBeforeLearning(Exception):
    """A stop was asked while the oracle's episodes were being made (checked before each episode)."""


def _never() -> bool:
    return False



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


def save_trajectories(trajectories: Sequence[DemoTrajectory], path) -> None:
    """The trajectories in one uncompressed ``.npz`` (their states end to end, with each one's length and first
    success step), written atomically: a resumed run starts from them without making the demonstrations again."""
    path = Path(path)
    lengths = np.array([len(t.q) for t in trajectories], dtype=np.int64)
    empty = np.zeros((0, 2, 7))
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, lengths=lengths, first_success_step=np.array([t.first_success_step for t in trajectories], dtype=np.int64),
                 q=np.concatenate([t.q for t in trajectories]) if trajectories else empty,
                 qd=np.concatenate([t.qd for t in trajectories]) if trajectories else empty)
    os.replace(tmp, path)


def load_trajectories(path) -> tuple[DemoTrajectory, ...]:
    with np.load(path, allow_pickle=False) as npz:
        ends = np.cumsum(npz["lengths"])
        q, qd = np.split(npz["q"], ends[:-1]), np.split(npz["qd"], ends[:-1])
        return tuple(DemoTrajectory(q[i], qd[i], int(step)) for i, step in enumerate(npz["first_success_step"]))


def _batched(obs: dict) -> dict:
    return {k: np.asarray(v)[None] for k, v in obs.items()}


def add_oracle_demonstrations(model, env: gym.Env, episodes: int, seed: int, buffer=None, meeting: str = "start",
                              joint_lead: str = "rate", noise: float = 0.0, insertion: str = "latch",
                              oracle_class: type[InsertionOracle] = InsertionOracle,
                              stop_requested: Callable[[], bool] = _never) -> DemonstrationStats:
    """Run ``episodes`` oracle episodes on ``env`` (the run's env options and episode limit) and add every
    transition to ``buffer`` (default ``model.replay_buffer``). Seeds ``DEMO_SEED_OFFSET + 1000 * seed + i``:
    starts never used for training, evaluation or the choice of the best model. ``noise > 0``: every executed
    action is the oracle's plus Gaussian noise of that standard deviation (clipped to [-1, 1]; DART, Laskey et
    al. 2017), so the demonstrations also visit states off the oracle's own path, where its next actions show
    how it corrects; the transition stores the executed action. ``oracle_class``: a subclass that labels
    another action form (a probe's, scripts/bc_ceiling.py ``--joint-action cartesian``). ``stop_requested`` is
    asked before each episode; when it says yes, ``StoppedBeforeLearning`` is raised."""
    buffer = model.replay_buffer if buffer is None else buffer
    steps = successes = 0
    trajectories = []
    for episode in range(episodes):
        if stop_requested():
            raise StoppedBeforeLearning(f"stopped after {episode} of {episodes} demonstrations")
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


@dataclasses.dataclass
class LabelledStates:
    """States a policy visited, each with the oracle's action there (a DAgger data set): the policy's observations
    (the ``Dict`` entries as arrays, one row per state, the episode's own goal) and ``actions`` (rows x action dim).
    Labels for behaviour cloning only: the executed action was the policy's, so a row is not a transition."""

    observations: dict[str, np.ndarray]
    actions: np.ndarray

    @classmethod
    def empty(cls, observation_space, action_dim: int) -> "LabelledStates":
        return cls({k: np.zeros((0, *s.shape), dtype=np.float32) for k, s in observation_space.spaces.items()},
                   np.zeros((0, action_dim), dtype=np.float32))

    def __len__(self) -> int:
        return int(self.actions.shape[0])

    def extend(self, observations: list[dict], actions: list[np.ndarray]) -> None:
        if not actions:
            return
        self.observations = {k: np.concatenate([v, np.stack([np.asarray(o[k], dtype=np.float32) for o in observations])])
                             for k, v in self.observations.items()}
        self.actions = np.concatenate([self.actions, np.stack(actions).astype(np.float32)])

    def save(self, path) -> None:
        """One uncompressed ``.npz`` (the observation entries as ``observations.KEY``), written atomically."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(f, actions=self.actions, **{f"observations.{k}": v for k, v in self.observations.items()})
        os.replace(tmp, path)

    @classmethod
    def load(cls, path) -> "LabelledStates":
        with np.load(path, allow_pickle=False) as npz:
            observations = {name.split(".", 1)[1]: npz[name] for name in npz.files if name.startswith("observations.")}
            return cls(observations, npz["actions"])


@dataclasses.dataclass(frozen=True)
class RolloutStats:
    episodes: int
    env_steps: int
    successes: int  # the policy's own episodes that ended inserted
    disagreement: float  # median over the states of max_i |policy's action_i - oracle's action_i|


def label_rollouts(model, env: gym.Env, episodes: int, seed: int, first_index: int,
                   labels: LabelledStates, stop_requested: Callable[[], bool] = _never) -> RolloutStats:
    """One DAgger round: ``episodes`` episodes of ``model``'s deterministic policy on ``env``, from the run's
    demonstration starts ``first_index``, ``first_index + 1``, ... (``DEMO_SEED_OFFSET + SEED_STRIDE * seed + i``:
    never a training, evaluation or selection start); every state visited goes into ``labels`` with the
    state-only oracle's action there. The executed actions are the policy's (the oracle only labels).
    ``stop_requested``: as for ``add_oracle_demonstrations``."""
    policy = FastPolicy(model)
    steps = successes = 0
    disagreement = []
    for i in range(episodes):
        if stop_requested():
            raise StoppedBeforeLearning(f"stopped after {i} of {episodes} DAgger episodes")
        obs, _ = env.reset(seed=DEMO_SEED_OFFSET + SEED_STRIDE * seed + first_index + i)
        oracle = InsertionOracle(env, **STATE_ONLY_ORACLE)
        oracle.reset()
        seen, labelled = [], []
        done = False
        info: dict = {}
        while not done:
            label = oracle.act()
            own = np.asarray(policy.predict(obs, deterministic=True)[0], dtype=np.float32)
            disagreement.append(float(np.max(np.abs(own - label))))
            seen.append(obs)
            labelled.append(label)
            obs, _, terminated, truncated, info = env.step(own)
            done = terminated or truncated
            steps += 1
        labels.extend(seen, labelled)
        successes += bool(info.get("is_success"))
    return RolloutStats(episodes=episodes, env_steps=steps, successes=successes,
                        disagreement=float(np.median(disagreement)) if disagreement else float("nan"))
