"""The spread of start poses that ``initial_offset`` gives: end-effector distance, peg tip to goal, and
the angle between the two approach axes, over many seeds.

    .venv/bin/python scripts/start_distribution.py [--initial-offset 0.1] [--episodes 200]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import envs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--initial-offset", type=float, nargs="+", default=[0.0, 0.01, 0.05, 0.1])
    parser.add_argument("--episodes", type=int, default=200)
    args = parser.parse_args()
    env = gym.make(envs.ENV_ID)
    u = env.unwrapped
    print(f"{'initial_offset':>15}{'ee distance m (min/median/max)':>34}{'tip to goal m':>26}{'axis angle deg':>24}")
    for offset in args.initial_offset:
        ee, tip, angle = [], [], []
        for seed in range(args.episodes):
            obs, _ = env.reset(seed=seed, options={"initial_offset": offset})
            s_peg, s_hole = u._states
            ee.append(np.linalg.norm(s_hole.ee_pos - s_peg.ee_pos))
            tip.append(np.linalg.norm(obs["achieved_goal"][:3] - obs["desired_goal"][:3]))
            angle.append(np.degrees(np.arccos(np.clip(-np.dot(s_peg.ee_rot[:, 2], s_hole.ee_rot[:, 2]), -1, 1))))
        fmt = lambda v: f"{np.min(v):.2f}/{np.median(v):.2f}/{np.max(v):.2f}"  # noqa: E731
        print(f"{offset:>15}{fmt(ee):>34}{fmt(tip):>26}{fmt(angle):>24}")
    env.close()


if __name__ == "__main__":
    main()
