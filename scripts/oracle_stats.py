"""Insertions of the scripted oracle over seeds, per action space and clearance: success, steps, penetration.

    .venv/bin/python scripts/oracle_stats.py [--seeds 10] [--first-seed 0] [--clearances 2 0.5] [--profile sim]

``--first-seed 5000000 --seeds 50``: the 50 fresh episodes the learned policies are evaluated on (docs/TRAINING.md).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym

import envs
from envs.oracle import INSERTIONS, JOINT_LEADS, MEETINGS, InsertionOracle


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=0, help="episode seeds first-seed .. first-seed + seeds - 1")
    parser.add_argument("--clearances", type=float, nargs="+", default=[2.0, 0.5])
    parser.add_argument("--profile", default="sim", choices=envs.CONTROLLER_PROFILES)
    parser.add_argument("--action-spaces", nargs="+", default=list(envs.ACTION_SPACES), choices=envs.ACTION_SPACES)
    parser.add_argument("--joint-target", default="absolute", choices=["absolute", "delta"], help="joint_position's action form")
    parser.add_argument("--meeting", default="start", choices=MEETINGS, help="the oracle's meeting pose (envs.oracle)")
    parser.add_argument("--joint-lead", default="rate", choices=JOINT_LEADS, help="the oracle's joint-position lead (envs.oracle)")
    parser.add_argument("--insertion", default="latch", choices=INSERTIONS, help="the oracle's insertion rule (envs.oracle)")
    args = parser.parse_args()
    print(f"{'action_space':<22}{'clearance mm':>13}{'inserted':>10}{'steps min/median/max':>22}{'deepest penetration mm':>24}{'wall s':>8}")
    for action_space in args.action_spaces:
        for clearance in args.clearances:
            env = gym.make(envs.ENV_ID, action_space=action_space, clearance_mm=clearance, controller_profile=args.profile,
                           joint_target=args.joint_target)
            oracle = InsertionOracle(env, meeting=args.meeting, joint_lead=args.joint_lead, insertion=args.insertion)
            steps, deepest, inserted = [], 0.0, 0
            start = time.perf_counter()
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                env.reset(seed=seed)
                oracle.reset()
                terminated = truncated = False
                while not (terminated or truncated):
                    _, _, terminated, truncated, info = env.step(oracle.act())
                    deepest = max(deepest, info["penetration_mm"])
                inserted += info["is_success"]
                steps.append(info["step"])
            env.close()
            steps.sort()
            span = f"{steps[0]}/{steps[len(steps) // 2]}/{steps[-1]}"
            print(f"{action_space:<22}{clearance:>13g}{f'{inserted}/{args.seeds}':>10}{span:>22}{deepest:>24.3f}{time.perf_counter() - start:>8.1f}")


if __name__ == "__main__":
    main()
