"""Where a trained policy's episodes end: inserted, jammed at the mouth, beside the hole, or away from it.

    .venv/bin/python scripts/failure_modes.py RUN_DIR [--checkpoint best|latest|final] [--episodes 20]
        [--seed 5000000] [--handover 0]

Each episode runs the run's model (deterministic) from a fresh start of the paper's spread, to the episode limit
(``terminate_on_success`` off, so that an insertion that is lost again shows). At the end, the peg tip in the
hole frame (lateral distance from the axis, height above the bottom), the peg's tilt against the hole axis and
the peg-hole contacts say which of these it is:

- ``inserted``: a success at the last step;
- ``short``: the tip inside the bore, more than 20 mm below the opening, but not deep enough for a success
  (stuck or stopped short of the bottom);
- ``mouth``: the tip within 20 mm of the opening's plane and at most an outer radius off the axis (jammed on the
  rim or hovering in front of it);
- ``beside``: the tip below the opening's plane, outside the bore and within three outer radii of the axis (it
  went past the hole, along its wall);
- ``away``: anything else (the arms never brought the peg to the hole).

``--handover N``: after each failed episode the state-only oracle (``envs.oracle``: home meeting, smooth
insertion) drives N more steps from where the policy left it, and the line says whether it inserted: whether
the state the policy ended in can be recovered from at all (the oracle is the only controller that knows how).
"""

from __future__ import annotations

import argparse

import numpy as np

from app.services.study_report import wilson
from envs.oracle import InsertionOracle
from worker.training.demonstrations import STATE_ONLY_ORACLE
from worker.training.probe import add_run_arguments, load_run

MOUTH_BAND_M = 0.020
KINDS = ("inserted", "short", "mouth", "beside", "away")


def classify(achieved_goal: np.ndarray, success: bool, geometry) -> tuple[str, float, float, float]:
    """``(kind, lateral_m, height_m, tilt_deg)`` of an end state from its achieved goal (tip, then the axis point,
    in the hole frame: ``envs.task``)."""
    tip, back = np.asarray(achieved_goal[:3], dtype=float), np.asarray(achieved_goal[3:6], dtype=float)
    axis = (back - tip) / max(np.linalg.norm(back - tip), 1e-12)
    tilt = float(np.degrees(np.arccos(np.clip(axis[2], -1.0, 1.0))))
    lateral, height = float(np.hypot(tip[0], tip[1])), float(tip[2])
    outer = geometry.hole_inner_radius_m + geometry.wall_thickness_m
    if success:
        kind = "inserted"
    elif 0.0 <= height < geometry.hole_depth_m - MOUTH_BAND_M and lateral <= geometry.hole_inner_radius_m:
        kind = "short"
    elif abs(height - geometry.hole_depth_m) <= MOUTH_BAND_M and lateral <= outer:
        kind = "mouth"
    elif height < geometry.hole_depth_m and geometry.hole_inner_radius_m < lateral <= 3 * outer:
        kind = "beside"
    else:
        kind = "away"
    return kind, lateral, height, tilt


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_arguments(parser, episodes=20)
    parser.add_argument("--handover", type=int, default=0, help="oracle steps after a failed episode (0: none)")
    args = parser.parse_args()
    run = load_run(args)
    model, path, preset = run.model, run.model_path, run.preset
    options = run.episode_options()
    steps = preset["env"]["max_episode_steps"]
    env = run.episode_env(extra_steps=args.handover)
    env_u = env.unwrapped
    peg, hole = env_u.arms
    counts = dict.fromkeys(KINDS, 0)
    recovered = 0
    print(f"model {path} ({model.num_timesteps} env steps), env {options}, {steps} steps per episode")
    for i in range(args.episodes):
        obs, info = env.reset(seed=args.seed + i)
        for _ in range(steps):
            action, _ = model.predict(obs, deterministic=True)
            obs, _, _, _, info = env.step(action)
        kind, lateral, height, tilt = classify(obs["achieved_goal"], bool(info["is_success"]), env_u.geometry)
        counts[kind] += 1
        contacts = env_u.sim.client.getContactPoints(bodyA=peg.body, bodyB=hole.body)
        line = (f"episode {i} (seed {args.seed + i}): {kind:8s} tip {1000 * lateral:5.1f} mm off the axis, "
                f"{1000 * height:6.1f} mm above the bottom, tilt {tilt:4.1f} deg, {len(contacts)} peg-hole contacts, "
                f"goal distance {info['goal_distance_mm']:.0f} mm")
        if args.handover and kind != "inserted":
            oracle = InsertionOracle(env, **STATE_ONLY_ORACLE)
            oracle.reset()
            for _ in range(args.handover):
                obs, _, _, _, info = env.step(oracle.act())
            recovered += bool(info["is_success"])
            line += f"; the oracle after it: {'inserted' if info['is_success'] else 'not inserted'}"
        print(line, flush=True)
    low, high = wilson(counts["inserted"], args.episodes)
    summary = ", ".join(f"{k} {counts[k]}" for k in KINDS)
    print(f"{args.episodes} episodes: {summary} (inserted: Wilson 95% {low:.2f}-{high:.2f})")
    if args.handover:
        failed = args.episodes - counts["inserted"]
        print(f"the oracle inserted after {recovered} of the {failed} failed episodes ({args.handover} steps each)")


if __name__ == "__main__":
    main()
