"""Where a policy presses past the physical bound while inserted: on the hole's bottom, its wall or its rim.

    .venv/bin/python scripts/press_location.py RUN_DIR [--checkpoint best|latest|final] [--episodes 20]
        [--seed 5000000] [--clearance-mm 0.5]

Each episode runs the run's model (deterministic) from a fresh start to the episode limit. At every physics step
the deepest peg-hole contact is read (``pybullet.getContactPoints``, the contact the env's ``penetration_mm``
measures) and, where it is the step's deepest so far, placed in the hole frame (origin at the centre of the
hole's inner bottom, z up the hole axis): its height above the bottom, its distance from the axis, and how much
of its normal lies along the axis. A pressed step (inserted, deepest contact at or past half the clearance, the
evaluation's bound) is then one of

- ``bottom``: the normal along the axis (|n_z| > 0.5): the peg's end pushed into the hole's bottom;
- ``rim``: a radial normal within ``RIM_BAND_MM`` of the opening: the peg, tilted, pressed against the rim;
- ``wall``: a radial normal lower down: against the bore's wall.

The bound exists for the wall (a peg pushed into the wall instead of the hole, docs/ENVIRONMENT.md "Physical
success"); a bottom press is a hard push along the axis, which the same bound judges (session 30, docs/RESULTS.md).
Per episode one JSON line (its first inserted step, its first and deepest pressed steps and where, how many
of its steps pressed per place); then the count of failed episodes per kind: not inserted at the end, or
inserted and pressed, by the place of its deepest press. ``--clearance-mm`` runs in another hole than the run's (a 2 mm model at 0.5 mm).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import gymnasium as gym
import numpy as np

from envs.assets import TOOL_LINK
from worker.training.probe import add_run_arguments, load_run

RIM_BAND_MM = 5.0
PLACES = ("bottom", "wall", "rim")


def contact_in_hole_frame(position_on_hole, normal_on_hole, hole_pos, hole_rot, bottom_thickness_m: float) -> tuple[float, float, float]:
    """A contact point and normal (world frame, on the hole's body) as (height above the inner bottom, distance from
    the axis) in mm and the normal's axial share |n_z|."""
    origin = np.asarray(hole_pos) + np.asarray(hole_rot)[:, 2] * bottom_thickness_m
    p = np.asarray(hole_rot).T @ (np.asarray(position_on_hole) - origin)
    n = np.asarray(hole_rot).T @ np.asarray(normal_on_hole)
    return 1000.0 * float(p[2]), 1000.0 * float(np.hypot(p[0], p[1])), abs(float(n[2]))


def place(height_mm: float, axial: float, hole_depth_mm: float) -> str:
    """Which part of the hole a contact is on: its bottom (normal along the axis), its rim or its wall."""
    if axial > 0.5:
        return "bottom"
    return "rim" if height_mm >= hole_depth_mm - RIM_BAND_MM else "wall"


class DeepestContact:
    """Wraps the env's ``sim.max_penetration_m`` so that each policy step's deepest peg-hole contact is also
    placed in the hole frame (the env's own measure is unchanged: the wrapper returns what it returns)."""

    def __init__(self, env: gym.Env) -> None:
        u = env.unwrapped
        self.sim, self.geometry = u.sim, u.task.geometry
        self._measure = u.sim.max_penetration_m
        u.sim.max_penetration_m = self._wrapped
        self.reset()

    def reset(self) -> None:
        self.depth_m, self.height_mm, self.radius_mm, self.axial = 0.0, None, None, None

    def _wrapped(self, body_a: int, body_b: int) -> float:
        depth = self._measure(body_a, body_b)
        if depth > self.depth_m:
            client = self.sim.client
            c = min(client.getContactPoints(bodyA=body_a, bodyB=body_b), key=lambda c: c[8])
            link = client.getLinkState(body_b, TOOL_LINK, computeForwardKinematics=1)
            rot = np.array(client.getMatrixFromQuaternion(link[5])).reshape(3, 3)
            self.depth_m = depth
            self.height_mm, self.radius_mm, self.axial = contact_in_hole_frame(c[6], c[7], link[4], rot,
                                                                                self.geometry.bottom_thickness_m)
        return depth


def summarize_episode(pressed_places: list[tuple[int, str, float]], physical: bool, inserted_at_end: bool,
                      first_inserted: int | None = None) -> dict:
    """One episode from its pressed steps, each (step, place, depth mm), and its first inserted step."""
    first = pressed_places[0] if pressed_places else None
    deepest = max(pressed_places, key=lambda p: p[2]) if pressed_places else None
    per_place = Counter(p for _, p, _ in pressed_places)
    return {
        "physical": bool(physical),
        "inserted_at_end": bool(inserted_at_end),
        "first_inserted": first_inserted,
        "pressed_steps": len(pressed_places),
        "per_place": {k: per_place[k] for k in PLACES if per_place[k]},
        "first_press": None if first is None else {"step": first[0], "place": first[1], "depth_mm": round(first[2], 3)},
        "deepest_press": None if deepest is None else {"step": deepest[0], "place": deepest[1], "depth_mm": round(deepest[2], 3)},
    }


def failure_kind(row: dict) -> str | None:
    """Why an episode is not a physical success: ``not inserted``, or ``pressed: PLACE`` of its deepest press."""
    if row["physical"]:
        return None
    if not row["inserted_at_end"]:
        return "not inserted"
    return f"pressed: {row['deepest_press']['place']}" if row["deepest_press"] else "pressed: not located"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_arguments(parser, episodes=20)
    parser.add_argument("--clearance-mm", type=float, default=None, help="the hole to run in (default: the run's)")
    args = parser.parse_args()
    run = load_run(args)
    env = run.episode_env(args.clearance_mm)  # to the episode limit, as the evaluations run
    contact = DeepestContact(env)
    bound_mm = 1000.0 * env.unwrapped.task.max_physical_penetration_m
    hole_depth_mm = 1000.0 * env.unwrapped.task.geometry.hole_depth_m
    rows = []
    try:
        for i in range(args.episodes):
            obs, info = env.reset(seed=args.seed + i)
            pressed, step, done, first_inserted = [], 0, False, None
            while not done:
                contact.reset()
                action, _ = run.model.predict(obs, deterministic=True)
                obs, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
                if info["is_success"] and first_inserted is None:
                    first_inserted = step
                if info["is_success"] and info["penetration_mm"] >= bound_mm:
                    pressed.append((step, place(contact.height_mm, contact.axial, hole_depth_mm), info["penetration_mm"]))
                step += 1
            rows.append({"episode": i, "seed": args.seed + i,
                         **summarize_episode(pressed, info["is_physical_success"], info["is_success"], first_inserted)})
    finally:
        env.close()
    print(f"model {run.model_path} ({run.model.num_timesteps} env steps), env {run.episode_options(args.clearance_mm)}, bound {bound_mm:g} mm")
    for row in rows:
        print(json.dumps(row))
    kinds = Counter(failure_kind(r) for r in rows)
    physical = kinds.pop(None, 0)
    print(f"{len(rows)} episodes: physical {physical}; failed {len(rows) - physical}: "
          + (", ".join(f"{k} {n}" for k, n in sorted(kinds.items())) or "none"))


if __name__ == "__main__":
    main()
