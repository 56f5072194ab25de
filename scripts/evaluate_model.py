"""Evaluate a saved model on fresh episodes: success at the end (held), first success, final distance.

    .venv/bin/python scripts/evaluate_model.py RUN_DIR [--checkpoint best|latest|final] [--episodes 50]
        [--seed 5000000] [--set option=value ...]   (env options, e.g. --set controller_profile=real_safe)
        [--stiffness policy|nominal|oracle]           (variable impedance: whose stiffness actions to apply)

The env options come from the run's config.json; ``--set`` changes any of them for this evaluation.
``--stiffness`` is a probe of a variable-impedance policy: ``nominal`` replaces its stiffness actions by 0
(the Cartesian-impedance gains), ``oracle`` by the scripted oracle's schedule in the same state (nominal
while approaching, softer in translation while inserting); the pose actions stay the policy's. It also prints
how far the policy's own stiffness actions are from the oracle's.
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np

import envs
from app.services.study_report import wilson
from envs.oracle import InsertionOracle
from worker.training.probe import add_run_arguments, load_run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_arguments(parser, episodes=50)
    parser.add_argument("--set", action="append", default=[], metavar="OPTION=VALUE")
    parser.add_argument("--stiffness", default="policy", choices=["policy", "nominal", "oracle"])
    args = parser.parse_args()
    run = load_run(args)
    model, path, preset = run.model, run.model_path, run.preset
    options = run.env_options(("action_space", "clearance_mm", "initial_offset", "disturbance_n", "peg_offset_mm",
                               "cartesian_orientation", "joint_target"))
    options["terminate_on_success"] = preset["env"]["terminate_on_success"]
    for pair in args.set:
        key, _, raw = pair.partition("=")
        options[key] = json.loads(raw) if raw[:1].isdigit() or raw in ("true", "false") else raw
    env = gym.make(envs.ENV_ID, max_episode_steps=preset["env"]["max_episode_steps"], **options)
    stiffness = env.unwrapped.stiffness_action_indices
    if args.stiffness != "policy" and not len(stiffness):
        parser.error(f"--stiffness {args.stiffness}: only a variable_impedance run has stiffness actions "
                     f"(this run: {options['action_space']})")
    oracle = InsertionOracle(env) if len(stiffness) else None
    held, physical, first, final, stiffness_gap, stiffness_own = [], [], [], [], [], []
    for i in range(args.episodes):
        obs, info = env.reset(seed=args.seed + i)
        if oracle is not None:
            oracle.reset()
        first_success = None
        terminated = truncated = False
        while not (terminated or truncated):
            action, _ = model.predict(obs, deterministic=True)
            if oracle is not None:
                oracle_action = oracle.act()  # every step: the oracle's insertion phase follows the state
                stiffness_gap.append(np.abs(action[stiffness] - oracle_action[stiffness]))
                stiffness_own.append(action[stiffness].copy())
                if args.stiffness != "policy":
                    action = action.copy()
                    action[stiffness] = 0.0 if args.stiffness == "nominal" else oracle_action[stiffness]
            obs, _, terminated, truncated, info = env.step(action)
            if info["is_success"] and first_success is None:
                first_success = info["step"]
        held.append(info["is_success"])
        physical.append(info["is_physical_success"])  # and no contact deeper than half the clearance while inserted
        first.append(first_success)
        final.append(info["goal_distance_mm"])
    reached = [f for f in first if f is not None]
    low, high = wilson(int(np.sum(held)), args.episodes)
    p_low, p_high = wilson(int(np.sum(physical)), args.episodes)
    print(f"model {path} ({model.num_timesteps} env steps), env {options}, stiffness actions: {args.stiffness}")
    if stiffness_gap:
        gap = np.mean(stiffness_gap, axis=0)
        print("policy's stiffness actions vs the oracle's, mean |difference| per component (action units, [-1, 1]): "
              + " ".join(f"{g:.2f}" for g in gap))
        print("policy's own stiffness actions, mean per component (0: nominal, -1/+1: the softest/stiffest): "
              + " ".join(f"{g:+.2f}" for g in np.mean(stiffness_own, axis=0)))
    print(
        f"{args.episodes} episodes: inserted at the end {int(np.sum(held))}/{args.episodes} (Wilson 95% {low:.2f}-{high:.2f}), "
        f"physically (the service's success) {int(np.sum(physical))}/{args.episodes} ({p_low:.2f}-{p_high:.2f}), "
        f"inserted at some step {len(reached) / args.episodes:.0%}, "
        f"first insertion at step median {np.median(reached) if reached else float('nan'):.0f} "
        f"(min {min(reached) if reached else '-'}, max {max(reached) if reached else '-'}), "
        f"final goal distance median {np.median(final):.1f} mm"
    )


if __name__ == "__main__":
    main()
