"""Gradient steps per second of the demonstration recipe's update against SB3's SAC, side by side.

Every variant trains on the same filled buffers (random episodes of the run's env: the cost of an update does not
depend on what the transitions are), ``--steps`` gradient steps of batch 256 per timing, the variants in alternating
order over ``--repeats`` rounds so that drift in the machine's speed falls on all alike; figures are means. No env
steps are timed: this is the update's cost alone (what the BC term, the second buffer, LayerNorm, the
standardisation and the physical reward's relabelling from kept infos add), the part that bounds a run at one
gradient step per env step.

    .venv/bin/python bench/recipe_speed.py [--action-space joint_position] [--steps 300] [--repeats 3]
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch

from stable_baselines3.common.logger import configure as configure_logger

from jobs.config import TrainConfig
from worker.training.train import build_model, make_demo_buffer, make_env

RECIPE = dict(demonstrations=10, demo_batch_share=0.5)
VARIANTS = {
    "SB3 SAC (plain recipe)": {},
    "own buffer, share 0.5": RECIPE,
    "+ BC, Q-filter": {**RECIPE, "bc_weight": 5.0},
    "+ BC, no Q-filter": {**RECIPE, "bc_weight": 5.0, "q_filter": False},
    "+ LayerNorm critics": {**RECIPE, "bc_weight": 5.0, "critic_layer_norm": True},
    "+ standardised inputs": {**RECIPE, "bc_weight": 5.0, "normalize_observations": True},
    "+ BC on the sampled action": {**RECIPE, "bc_weight": 5.0, "q_filter": False, "bc_on_samples": True},
    "all (+ residual actor for JP)": {**RECIPE, "bc_weight": 5.0, "q_filter": False, "critic_layer_norm": True,
                                      "normalize_observations": True, "joint_residual": True},
    # the relabelling reads each row's kept contact depth (a copied info per relabelled goal)
    "all + physical reward": {**RECIPE, "bc_weight": 5.0, "q_filter": False, "critic_layer_norm": True,
                              "normalize_observations": True, "joint_residual": True, "physical_reward": True},
}


def fill(buffer, env, episodes: int, seed: int) -> None:
    for e in range(episodes):
        obs, _ = env.reset(seed=seed + e)
        done = False
        while not done:
            action = env.action_space.sample()
            nxt, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            buffer.add({k: v[None] for k, v in obs.items()}, {k: v[None] for k, v in nxt.items()}, action[None],
                       np.array([reward]), np.array([done]), [{**info, "TimeLimit.truncated": bool(truncated)}])
            obs = nxt


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--action-space", default="joint_position")
    parser.add_argument("--steps", type=int, default=300, help="gradient steps per timing")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=3, help="random 400-step episodes in each buffer")
    args = parser.parse_args()
    torch.set_num_threads(1)
    models, envs_ = {}, []
    for name, options in VARIANTS.items():
        config = TrainConfig(action_space=args.action_space, clearance_mm=2.0, seed=0, preset="demos", **options)
        preset = config.resolved_preset()
        env = make_env(config, preset)
        envs_.append(env)
        model = build_model(config, preset, env, "cpu")
        model.set_logger(configure_logger(None, []))
        fill(model.replay_buffer, env, args.episodes, seed=0)
        if config.demonstrations and config.demo_batch_share:
            demo = make_demo_buffer(model, config, preset)
            fill(demo, env, args.episodes, seed=100)
            model.attach_demonstrations(demo)
        models[name] = model
    times = {name: [] for name in models}
    order = list(models)
    for r in range(args.repeats):
        for name in (order if r % 2 == 0 else order[::-1]):
            model = models[name]
            start = time.perf_counter()
            model.train(gradient_steps=args.steps, batch_size=256)
            times[name].append(time.perf_counter() - start)
    print(f"machine: {platform.node()} ({platform.processor() or platform.machine()}), torch {torch.__version__}, 1 thread; "
          f"{args.action_space}, batch 256, 2 x 256 networks, {args.steps} gradient steps x {args.repeats} repeats")
    base = args.steps / np.mean(times[order[0]])
    print(f"{'variant':<32}{'gradient steps/s':>18}{'vs SB3 SAC':>12}")
    for name in order:
        rate = args.steps / np.mean(times[name])
        print(f"{name:<32}{rate:>18.1f}{rate / base:>12.2f}")
    for env in envs_:
        env.close()


if __name__ == "__main__":
    main()
