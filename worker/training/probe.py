"""What the probes under scripts/ share: the run directory they read, the checkpoint they load, the fresh episodes
they run (``add_run_arguments``), and the policy alone out of that checkpoint (``load_run``).

A probe runs a trained run's policy on episodes of its own choosing, outside the service's evaluation jobs; this
module is the one place that says how such a policy is taken out of a run directory (``jobs.artifacts.RunLayout``).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import torch
from stable_baselines3 import SAC

import envs
from jobs.artifacts import RunLayout
from worker.training.train import load_policy

FRESH_SEED = 5_000_000  # the first of the fresh episodes docs/RESULTS.md reads (training and evaluation seeds differ)
# The env options a probe's episode takes from the run: its task, not its disturbance or peg offset (a probe of
# where a policy fails runs it undisturbed).
EPISODE_ENV_KEYS = ("action_space", "clearance_mm", "initial_offset", "cartesian_orientation", "joint_target")


def add_run_arguments(parser: argparse.ArgumentParser, episodes: int) -> argparse.ArgumentParser:
    """The arguments every probe takes: the run directory, its checkpoint, how many fresh episodes from which
    seed."""
    parser.add_argument("run", type=Path, help="a run directory (dualarm train's, or artifacts/runs/ID)")
    parser.add_argument("--checkpoint", default="best", choices=["best", "latest", "final"])
    parser.add_argument("--episodes", type=int, default=episodes)
    parser.add_argument("--seed", type=int, default=FRESH_SEED, help="first episode seed (training and eval seeds differ)")
    return parser


@dataclass(frozen=True)
class ProbedRun:
    """A run directory's record and the policy of one of its checkpoints."""

    layout: RunLayout
    config: dict  # the run's TrainConfig, as config.json holds it
    preset: dict  # its resolved preset
    model_path: Path
    model: SAC

    def env_options(self, keys: tuple[str, ...]) -> dict:
        """The env options among ``keys`` that the run's config sets."""
        return {key: self.config[key] for key in keys if key in self.config}

    def episode_options(self, clearance_mm: float | None = None) -> dict:
        """The options of ``episode_env``'s env: the run's task (``EPISODE_ENV_KEYS``), in the hole of
        ``clearance_mm`` where given, run to the episode limit (no end at the first insertion, as evaluations)."""
        options = {**self.env_options(EPISODE_ENV_KEYS), "terminate_on_success": False}
        if clearance_mm is not None:
            options["clearance_mm"] = clearance_mm
        return options

    def episode_env(self, clearance_mm: float | None = None, extra_steps: int = 0) -> gym.Env:
        """The run's env for a probe's episodes: ``episode_options``, limited to the run's episode length plus
        ``extra_steps`` (steps a probe takes after the policy's, e.g. an oracle's hand-over)."""
        steps = self.preset["env"]["max_episode_steps"] + extra_steps
        return gym.make(envs.ENV_ID, max_episode_steps=steps, **self.episode_options(clearance_mm))


def load_run(args: argparse.Namespace) -> ProbedRun:
    """The run and checkpoint that ``add_run_arguments``' arguments name, one torch thread (a probe runs beside
    training)."""
    torch.set_num_threads(1)
    layout = RunLayout(args.run)
    record = json.loads(layout.config.read_text())
    path = layout.checkpoint_model(args.checkpoint)
    return ProbedRun(layout, record["config"], record["preset"], path, load_policy(path))
