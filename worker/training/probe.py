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

import torch
from stable_baselines3 import SAC

from jobs.artifacts import RunLayout
from worker.training.train import load_policy

FRESH_SEED = 5_000_000  # the first of the fresh episodes docs/RESULTS.md reads (training and evaluation seeds differ)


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


def load_run(args: argparse.Namespace) -> ProbedRun:
    """The run and checkpoint that ``add_run_arguments``' arguments name, one torch thread (a probe runs beside
    training)."""
    torch.set_num_threads(1)
    layout = RunLayout(args.run)
    record = json.loads(layout.config.read_text())
    path = layout.checkpoint_model(args.checkpoint)
    return ProbedRun(layout, record["config"], record["preset"], path, load_policy(path))
