"""When a policy presses past the physical bound while inserted, and what the per-step physical reward pays for it.

    .venv/bin/python scripts/press_timing.py RUN_DIR [--checkpoint best|latest|final] [--episodes 20]
        [--seed 5000000] [--clearance-mm 0.5]

Each episode runs the run's model (deterministic) from a fresh start to the episode limit; every step's
insertion (``info["is_success"]``) and deepest contact (``info["penetration_mm"]``) are kept. Per episode: whether
it ended a physical success, its first inserted step, how many steps were inserted, how many of those pressed (a
contact at or past half the clearance, the evaluation's bound), when the first and last press came (steps after
the first insertion) and the per-step physical reward the episode collected (its inserted steps below the
bound: what ``physical_reward`` pays). The summary sets the failed insertions (inserted at the end, not physical)
beside the physical ones: if their presses are few and their reward is the physical episodes', the per-step
reward hardly tells them apart (the reason for ``terminate_on_press``, docs/TRAINING.md).
``--clearance-mm`` evaluates in another hole than the run's (a 2 mm model at 0.5 mm).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from worker.training.probe import add_run_arguments, load_run


def summarize_episode(inserted, depth_mm, bound_mm: float, physical: bool) -> dict:
    """One episode's presses from its per-step insertion flags and contact depths (mm)."""
    inserted, depth_mm = np.asarray(inserted, dtype=bool), np.asarray(depth_mm, dtype=float)
    steps_in = np.flatnonzero(inserted)
    first = int(steps_in[0]) if len(steps_in) else None
    pressed = np.flatnonzero(inserted & (depth_mm >= bound_mm))
    return {
        "physical": bool(physical),
        "inserted_at_end": bool(inserted[-1]) if len(inserted) else False,
        "first_inserted": first,
        "inserted_steps": int(inserted.sum()),
        "pressed_steps": int(len(pressed)),
        "first_press_after": int(pressed[0]) - first if len(pressed) else None,
        "last_press_after": int(pressed[-1]) - first if len(pressed) else None,
        "deepest_inserted_mm": round(float(depth_mm[inserted].max()), 3) if inserted.any() else None,
        "reward": int((inserted & (depth_mm < bound_mm)).sum()),
    }


def _median(rows: list[dict], key: str) -> str:
    values = [r[key] for r in rows if r[key] is not None]
    return f"{np.median(values):.0f}" if values else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_arguments(parser, episodes=20)
    parser.add_argument("--clearance-mm", type=float, default=None, help="the hole to evaluate in (default: the run's)")
    args = parser.parse_args()
    run = load_run(args)
    model, path = run.model, run.model_path
    env = run.episode_env(args.clearance_mm)  # to the episode limit: a press after the first insertion shows
    bound_mm = 1000.0 * env.unwrapped.task.max_physical_penetration_m
    rows = []
    try:
        for i in range(args.episodes):
            obs, info = env.reset(seed=args.seed + i)
            inserted, depth = [], []
            done = False
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
                inserted.append(info["is_success"])
                depth.append(info["penetration_mm"])
            rows.append({"episode": i, **summarize_episode(inserted, depth, bound_mm, info["is_physical_success"])})
    finally:
        env.close()
    print(f"model {path} ({model.num_timesteps} env steps), env {run.episode_options(args.clearance_mm)}, bound {bound_mm:g} mm")
    for row in rows:
        print(json.dumps(row))
    failed = [r for r in rows if r["inserted_at_end"] and not r["physical"]]
    physical = [r for r in rows if r["physical"]]
    print(f"{len(rows)} episodes: physical {len(physical)}, inserted at the end but not physical {len(failed)}")
    for label, group in (("not physical", failed), ("physical", physical)):
        if group:
            print(f"{label}: median inserted steps {_median(group, 'inserted_steps')}, pressed steps "
                  f"{_median(group, 'pressed_steps')}, first press {_median(group, 'first_press_after')} and last "
                  f"{_median(group, 'last_press_after')} steps after the first insertion, per-step physical reward "
                  f"{_median(group, 'reward')}")


if __name__ == "__main__":
    main()
