"""How deep the peg sinks into the hole walls, by solver substeps, when pushed hard at 0.5 mm clearance.

The oracle inserts gently; a learned policy may not. Here the oracle's peg arm also presses sideways
(an extra full-scale Cartesian lead along world z, i.e. 10 mm, during insertion), the case where
penetration grows with force. Prints the deepest penetration per setting. Used to choose
``PROFILES["sim"].solver_substeps`` (docs/ENVIRONMENT.md, "Contacts").

    .venv/bin/python scripts/penetration_probe.py [--seeds 3]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import envs
import envs.dual_arm_env as dual_arm_env
from envs.oracle import InsertionOracle
from envs.sim import PhysicsProfile


def deepest_penetration(substeps: int, seed: int, side_push: float, clearance_mm: float) -> tuple[float, bool]:
    original = dual_arm_env.PROFILES["sim"]
    dual_arm_env.PROFILES["sim"] = PhysicsProfile(physics_hz=240.0, solver_substeps=substeps)
    try:
        env = gym.make(envs.ENV_ID, action_space="cartesian_impedance", clearance_mm=clearance_mm, terminate_on_success=False)
        env.reset(seed=seed)
        oracle = InsertionOracle(env)
        oracle.reset()
        deepest, inserted = 0.0, False
        for _ in range(400):
            action = oracle.act()
            if oracle.phase == "insert":
                action[2] = np.clip(action[2] + side_push, -1.0, 1.0)
            _, _, _, _, info = env.step(action)
            deepest = max(deepest, info["penetration_mm"])
            inserted |= info["is_success"]
        env.close()
        return deepest, inserted
    finally:
        dual_arm_env.PROFILES["sim"] = original


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--clearance-mm", type=float, default=0.5)
    args = parser.parse_args()
    print(f"clearance {args.clearance_mm} mm; half of it is {args.clearance_mm / 2} mm")
    print(f"{'solver substeps':>16}{'push':>10}{'deepest penetration, mm (per seed)':>40}")
    for substeps in (1, 2, 4):
        for side_push in (0.0, 1.0):
            results = [deepest_penetration(substeps, s, side_push, args.clearance_mm) for s in range(args.seeds)]
            label = "gentle" if side_push == 0 else "sideways"
            print(f"{substeps:>16}{label:>10}{'  '.join(f'{d:.3f}' for d, _ in results):>40}")


if __name__ == "__main__":
    main()
