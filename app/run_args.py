"""The training-config options shared by `dualarm train` (local) and `dualarm submit` (through the API)."""

from __future__ import annotations

import argparse
import json

from envs.config import ACTION_SPACES, CARTESIAN_ORIENTATIONS, JOINT_TARGETS
from jobs.vocabulary import CURRICULA, PRESET_NAMES


def add_run_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--action-space", required=True, choices=ACTION_SPACES)
    p.add_argument("--clearance-mm", type=float, required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--preset", default="fast", choices=PRESET_NAMES, help="jobs/presets/*.toml")
    budget = p.add_mutually_exclusive_group()
    budget.add_argument("--total-timesteps", type=int, help="env steps (default: the preset's budget)")
    budget.add_argument("--epochs", type=int, help="episodes (default: the preset's budget)")
    p.add_argument("--initial-offset", type=float, default=0.10)
    p.add_argument("--disturbance-n", type=float, default=0.0, help="training-time disturbance force, N")
    p.add_argument("--peg-offset-mm", type=float, default=0.0, help="training-time peg offset, mm")
    p.add_argument(
        "--cartesian-orientation", default="action", choices=CARTESIAN_ORIENTATIONS,
        help="fixed: the controller holds the approach axis and the policy commands position only (easier; not the paper)",
    )
    p.add_argument(
        "--joint-target", default="absolute", choices=JOINT_TARGETS,
        help="joint_position: the action is the desired configuration (absolute, the paper) or a change of it (delta)",
    )
    p.add_argument(
        "--demonstrations", type=int, default=0, metavar="N",
        help="put N episodes of the scripted oracle into the replay buffer before training (default 0: the plain recipe)",
    )
    p.add_argument(
        "--curriculum", default="none", choices=CURRICULA,
        help="start_spread: train from a narrow start spread widened as training succeeds (evaluation: the full spread)",
    )
    demo = p.add_argument_group("demonstration recipe (docs/TRAINING.md; each needs --demonstrations)")
    demo.add_argument("--demo-batch-share", type=float, default=0.0, metavar="F",
                      help="fraction of every batch from the demonstrations' own buffer, 0 to 0.9 (default 0: they share the policy's)")
    demo.add_argument("--bc-weight", type=float, default=0.0, metavar="W",
                      help="Q-filtered behaviour cloning on demonstration samples (default 0: none; needs --demo-batch-share)")
    demo.add_argument("--no-q-filter", dest="q_filter", action="store_false",
                      help="clone every demonstrated action (default: only where the critic prefers it, the Q-filter)")
    demo.add_argument("--bc-pretrain-steps", type=int, default=0, metavar="N",
                      help="behaviour-cloning gradient steps before the first online step (default 0; needs --demo-batch-share)")
    demo.add_argument("--demo-starts", type=float, default=0.0, metavar="F",
                      help="fraction of training episodes started from demonstration states (reverse curriculum; default 0)")
    demo.add_argument("--critic-layer-norm", action="store_true", help="LayerNorm in the critics")
    demo.add_argument("--normalize-observations", action="store_true",
                      help="running standardisation of observations and goals inside the policy")
    demo.add_argument("--joint-residual", action="store_true",
                      help="joint_position, absolute targets: the actor outputs q_desired around the current configuration, "
                           "its learned part at the delta form's scale (docs/TRAINING.md)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a preset value, e.g. --set learning_rate=3e-4")


def parse_overrides(pairs: list[str]) -> dict:
    """``--set key=value`` pairs -> a dict for ``SacOverrides`` (which validates names, types and ranges)."""
    out = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--set expects key=value (got {pair!r})")
        try:
            out[key] = json.loads(raw)  # numbers, lists ([256, 256]), true/false
        except json.JSONDecodeError:
            out[key] = raw  # a bare word such as auto or episode
    return out


def run_config_from_args(args: argparse.Namespace) -> dict:
    config = {
        "action_space": args.action_space,
        "clearance_mm": args.clearance_mm,
        "seed": args.seed,
        "preset": args.preset,
        "initial_offset": args.initial_offset,
        "disturbance_n": args.disturbance_n,
        "peg_offset_mm": args.peg_offset_mm,
        "cartesian_orientation": args.cartesian_orientation,
        "joint_target": args.joint_target,
        "demonstrations": args.demonstrations,
        "curriculum": args.curriculum,
        "demo_batch_share": args.demo_batch_share,
        "bc_weight": args.bc_weight,
        "q_filter": args.q_filter,
        "bc_pretrain_steps": args.bc_pretrain_steps,
        "demo_starts": args.demo_starts,
        "critic_layer_norm": args.critic_layer_norm,
        "normalize_observations": args.normalize_observations,
        "joint_residual": args.joint_residual,
        "overrides": parse_overrides(args.set or []),
    }
    if args.total_timesteps is not None:
        config["total_timesteps"] = args.total_timesteps
    if args.epochs is not None:
        config["epochs"] = args.epochs
    return config
