"""The ``dualarm`` command."""

from __future__ import annotations

import argparse
import sys
import time

from app.settings import get_settings


def _env_demo(args: argparse.Namespace) -> int:
    # Imported here: the CLI (and later the API process) must start without loading pybullet.
    import gymnasium as gym
    import numpy as np

    import envs
    from envs.oracle import InsertionOracle

    if args.episodes < 1:
        print(f"error: --episodes must be >= 1 (got {args.episodes})", file=sys.stderr)
        return 2
    settings = get_settings()
    out_dir = settings.data_dir / "episodes"
    out_dir.mkdir(parents=True, exist_ok=True)
    action_spaces = envs.ACTION_SPACES if args.action_space == "all" else (args.action_space,)
    print(f"env-demo: scripted oracle on {envs.ENV_ID}, clearance {args.clearance_mm} mm, seeds {args.seed}..{args.seed + args.episodes - 1}")
    failures = 0
    for action_space in action_spaces:
        try:
            env = gym.make(envs.ENV_ID, action_space=action_space, clearance_mm=args.clearance_mm, record=True)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        oracle = InsertionOracle(env)
        for episode in range(args.episodes):
            seed = args.seed + episode
            start = time.perf_counter()
            obs, info = env.reset(seed=seed)
            oracle.reset()
            deepest = 0.0
            terminated = truncated = False
            while not (terminated or truncated):
                obs, reward, terminated, truncated, info = env.step(oracle.act())
                deepest = max(deepest, info["penetration_mm"])
            recording = env.unwrapped.recording()
            path = out_dir / f"env-demo_{action_space}_{args.clearance_mm:g}mm_seed{seed}.npz"
            path.write_bytes(recording.to_bytes())
            ok = bool(info["is_success"])
            failures += not ok
            print(
                f"  {action_space:<20} seed {seed:<4} {'inserted' if ok else 'FAILED  '} after {info['step']:>3} steps "
                f"({info['step'] / 60:.2f} s simulated, {time.perf_counter() - start:.1f} s wall), "
                f"deepest penetration {deepest:.3f} mm, goal distance {info['goal_distance_mm']:.1f} mm -> {path}"
            )
        env.close()
    total = len(action_spaces) * args.episodes
    print(f"{total - failures}/{total} insertions succeeded")
    return 0 if failures == 0 else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dualarm", description="Dual-arm peg-in-hole with SAC + HER: an experiment service.")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("env-demo", help="run the scripted oracle on the environment and print each outcome")
    demo.add_argument("--action-space", default="all", help="joint_position | cartesian_impedance | variable_impedance | all")
    demo.add_argument("--clearance-mm", type=float, default=0.5, help="hole minus peg diameter, mm, in (0, 10]")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--episodes", type=int, default=2, help="episodes per action space")
    demo.set_defaults(func=_env_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
