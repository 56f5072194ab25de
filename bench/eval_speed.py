"""Evaluation throughput: episodes and policy steps per second of one worker's evaluation loop, per action
space, with SB3's ``predict`` and with ``FastPolicy`` (what the worker uses) side by side, beside the env alone
(random actions), and what the paper's evaluations cost per run and per study.

The policy is an SB3 SAC of the preset's network sizes (untrained: inference costs the same, and an untrained
policy runs every episode to its step limit, the worst case), driven by ``worker.training.evaluation.evaluate``
exactly as an evaluation job drives it (deterministic actions, one env, recording off).

    .venv/bin/python bench/eval_speed.py [--episodes 5] [--preset fast] [--kinds standard,disturbance_recovery]

A ``disturbance_recovery`` episode also runs its undisturbed reference episode (same start), so it costs two.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch

import envs
from jobs.config import TrainConfig
from jobs.evaluation import EvaluationConfig
from jobs.study import plan
from worker.training.evaluation import evaluate, make_eval_env
from worker.training.policy import FastPolicy

# Episodes of one study cell (action space x clearance x seed) at the paper's sizes: 60 x 3 disturbances (each with
# its reference), 3 x 50 peg offsets, 50 transfer episodes.
PAPER = plan("paper", max_runs=1000)


def paper_run_episodes() -> int:
    """Episodes the paper's evaluations run on one training run (a disturbance with its reference counts 2)."""
    return sum(e.episodes * (2 if e.config["kind"] == "disturbance_recovery" else 1) for e in PAPER.evaluations)


def measure(policy, env, config) -> tuple[float, float]:
    """(episodes/s, policy steps/s) of one evaluation; a disturbance episode's reference counted as one more."""
    steps = [0]
    twice = config.kind in ("disturbance", "disturbance_recovery")
    start = time.perf_counter()
    evaluate(policy, env, config, on_episode=lambda r, rec, ref: steps.__setitem__(0, steps[0] + r.episode_length))
    elapsed = time.perf_counter() - start
    factor = 2 if twice else 1  # untrained: the reference runs to the cap as the episode does
    return config.episodes * factor / elapsed, steps[0] * factor / elapsed


def env_alone(env, steps: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=5, help="episodes per measurement")
    parser.add_argument("--preset", default="fast", choices=["fast", "paper", "smoke"])
    parser.add_argument("--kinds", default="standard,disturbance_recovery")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (a worker's job uses 1)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    from stable_baselines3 import SAC, HerReplayBuffer

    print(f"machine: {platform.machine()} {platform.processor() or ''}, python {platform.python_version()}, torch {torch.__version__}, "
          f"{args.threads} torch thread(s), preset {args.preset}")
    print(f"{'action_space':<22}{'kind':<22}{'SB3 predict steps/s':>20}{'FastPolicy steps/s':>20}{'ratio':>7}"
          f"{'episodes/s':>11}{'env alone steps/s':>19}{'fast/env':>9}")
    rates = []
    for space in envs.ACTION_SPACES:
        run = TrainConfig(action_space=space, clearance_mm=2.0, seed=0, preset=args.preset)
        preset = run.resolved_preset()
        for kind in args.kinds.split(","):
            config = EvaluationConfig(run_id=1, kind=kind, settings=[40.0] if kind in ("disturbance", "disturbance_recovery") else [],
                                      episodes=args.episodes, seed=7)
            env = make_eval_env(run.env_options(), preset.env.max_episode_steps, config)
            model = SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer, learning_starts=preset.sac.learning_starts,
                        buffer_size=1000, policy_kwargs={"net_arch": {"pi": preset.sac.net_arch_pi, "qf": preset.sac.net_arch_qf}},
                        device="cpu", seed=0)
            _, slow = measure(model, env, config)
            episodes_s, fast = measure(FastPolicy(model), env, config)
            alone = env_alone(env, 1000, seed=7)
            env.close()
            rates.append(fast)
            print(f"{space:<22}{kind:<22}{slow:>20.0f}{fast:>20.0f}{fast / slow:>7.2f}{episodes_s:>11.2f}{alone:>19.0f}{fast / alone:>9.2f}")
    per_run = paper_run_episodes()
    rate = float(np.mean(rates))
    steps = per_run * 400
    print(f"\nthe paper's evaluations: {per_run} episodes of up to 400 steps per run, {per_run * len(PAPER.runs)} for its {len(PAPER.runs)} runs")
    print(f"at {rate:.0f} policy steps/s (the mean above): at most {steps / rate / 60:.0f} min per run on one worker, "
          f"{steps * len(PAPER.runs) / rate / 3600:.1f} h for the study (episodes that insert end sooner)")


if __name__ == "__main__":
    main()
