"""Replay-buffer checkpoint size: the filled rows (``worker/training/replay_buffer.py``) vs SB3's pickle of the
whole buffer, for the paper preset's 800k-transition HER buffer holding 10k and 100k transitions.

The buffer is the one training builds (``build_model``, the paper preset, joint position control); it is filled
with transitions drawn from the env's own spaces in 400-step episodes (the sizes depend on the rows held, not
on their values). Both files are written to a temporary directory and timed.

    .venv/bin/python bench/buffer_size.py [--transitions 10000 100000]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from jobs.config import TrainConfig
from worker.training import replay_buffer
from worker.training.train import build_model, make_env


def fill(buffer, env, n: int, episode: int = 400) -> None:
    space = env.observation_space
    rng = np.random.default_rng(0)
    for i in range(n):
        obs = {k: rng.uniform(-1, 1, (1, *s.shape)).astype(np.float32) for k, s in space.spaces.items()}
        nxt = {k: rng.uniform(-1, 1, (1, *s.shape)).astype(np.float32) for k, s in space.spaces.items()}
        done = (i + 1) % episode == 0
        buffer.add(obs, nxt, rng.uniform(-1, 1, (1, *env.action_space.shape)).astype(np.float32),
                   np.zeros(1, dtype=np.float32), np.array([done]), [{"TimeLimit.truncated": done}])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--transitions", type=int, nargs="+", default=[10_000, 100_000])
    args = parser.parse_args()
    config = TrainConfig(action_space="joint_position", clearance_mm=2.0, seed=0, preset="paper")
    preset = config.resolved_preset()
    print(f"machine: {platform.machine()} python {platform.python_version()}; paper preset, buffer {preset.sac.buffer_size} transitions")
    print(f"{'held':>9}{'rows file MB':>14}{'write s':>9}{'SB3 pickle MB':>15}{'write s':>9}{'ratio':>8}")
    env = make_env(config, preset)
    try:
        for n in args.transitions:
            model = build_model(config, preset, env, "cpu")
            fill(model.replay_buffer, env, n)
            with tempfile.TemporaryDirectory() as tmp:
                start = time.perf_counter()
                rows = replay_buffer.save_filled(model.replay_buffer, Path(tmp) / replay_buffer.FILE_NAME)
                rows_s = time.perf_counter() - start
                start = time.perf_counter()
                model.save_replay_buffer(Path(tmp) / replay_buffer.LEGACY_FILE_NAME)
                legacy_s = time.perf_counter() - start
                legacy = (Path(tmp) / replay_buffer.LEGACY_FILE_NAME).stat().st_size
            print(f"{n:>9}{rows / 2**20:>14.1f}{rows_s:>9.2f}{legacy / 2**20:>15.1f}{legacy_s:>9.2f}{legacy / rows:>8.1f}", flush=True)
            del model
    finally:
        env.close()


if __name__ == "__main__":
    main()
