"""How deep the peg sinks into the hole walls, by solver substeps, when pushed hard at 0.5 mm clearance.

The oracle inserts gently; a learned policy may not. Here, once the peg is inserted, the oracle's peg arm
also pushes it sideways as hard as the action space allows (``InsertionOracle(side_push_steps=...)``:
Cartesian impedance a 10 mm lead; joint position control every joint's set-point at its rate limit, ~55 mm
at the end-effector), the case where penetration grows with force. Prints the deepest penetration per
setting and whether the episode still counted as a physical success. Used to choose
``PROFILES["sim"].solver_substeps`` and the physical-success rule (docs/ENVIRONMENT.md, "Contacts").

    .venv/bin/python scripts/penetration_probe.py [--seeds 3] [--action-space joint_position]
"""

from __future__ import annotations

import argparse

import gymnasium as gym

import envs
import envs.dual_arm_env as dual_arm_env
from envs.oracle import InsertionOracle
from envs.sim import PhysicsProfile


PUSH_STEPS = 30


def pushed_episode(action_space: str, seed: int, clearance_mm: float, push_steps: int) -> tuple[dict, float]:
    """One oracle insertion with a sideways push of ``push_steps`` steps once inserted (0: gentle). Returns the
    last step's info (``max_penetration_mm``, ``max_penetration_inserted_mm``, ``is_physical_success``) and the
    push's end-effector lead per step (mm)."""
    env = gym.make(envs.ENV_ID, action_space=action_space, clearance_mm=clearance_mm, terminate_on_success=False)
    try:
        env.reset(seed=seed)
        oracle = InsertionOracle(env, side_push_steps=push_steps)
        oracle.reset()
        for _ in range(400):
            _, _, _, _, info = env.step(oracle.act())
        return info, oracle.push_lead_mm
    finally:
        env.close()


def deepest_penetration(action_space: str, substeps: int, seed: int, push_steps: int, clearance_mm: float):
    original = dual_arm_env.PROFILES["sim"]
    dual_arm_env.PROFILES["sim"] = PhysicsProfile(physics_hz=240.0, solver_substeps=substeps)
    try:
        return pushed_episode(action_space, seed, clearance_mm, push_steps)
    finally:
        dual_arm_env.PROFILES["sim"] = original


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--clearance-mm", type=float, default=0.5)
    parser.add_argument("--action-space", default="cartesian_impedance", choices=list(envs.ACTION_SPACES))
    parser.add_argument("--substeps", type=int, nargs="+", default=[1, 2, 4])
    args = parser.parse_args()
    print(f"{args.action_space}, clearance {args.clearance_mm} mm; a physical success stays below {args.clearance_mm / 2} mm")
    print(f"{'solver substeps':>16}{'push':>10}{'lead mm':>9}   deepest penetration while inserted, mm (physical success?) per seed")
    for substeps in args.substeps:
        for push_steps in (0, PUSH_STEPS):
            results = [deepest_penetration(args.action_space, substeps, s, push_steps, args.clearance_mm) for s in range(args.seeds)]
            label = "gentle" if push_steps == 0 else "sideways"
            lead = max(r[1] for r in results)
            cells = "  ".join(f"{i['max_penetration_inserted_mm']:.3f} ({'yes' if i['is_physical_success'] else 'no'})" for i, _ in results)
            print(f"{substeps:>16}{label:>10}{lead:>9.1f}   {cells}", flush=True)


if __name__ == "__main__":
    main()
