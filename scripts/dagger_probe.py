"""Is joint position's cloning failure a coverage failure? DAgger (Ross et al. 2011) with the oracle as the expert.

A probe, not a training option. Round 0 is ``scripts/bc_ceiling.py``'s clone: ``--demonstrations`` oracle episodes
from the demonstration seeds, ``--steps`` cloning steps. Each further round runs the current clone (its own
deterministic action, or the oracle's with probability ``--beta``) for ``--episodes-per-round`` episodes from
starts of their own (seeds 6000000 + 1000 * round + i: never an evaluation's, a run's or a demonstration's), labels
every state it visits with the oracle's action there, adds those labelled states to the clone's data and fits
``--steps`` more. The oracle must then be a function of the state alone: the home meeting pose and the smooth
insertion rule (``envs.oracle``; its latch and its start-dependent meeting pose are episode memory).

A labelled state is stored as a transition whose action is the oracle's label, not the executed action: fine
for cloning, which reads (observation, action) only; not a transition an RL critic could learn from.

After round 0 and every ``--eval-every`` rounds: deterministic episodes from the fresh seeds (default 5000000..).

    .venv/bin/python scripts/dagger_probe.py --action-space joint_position [--rounds 4] [--episodes-per-round 25]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from envs.oracle import JOINT_LEADS, InsertionOracle
from jobs.config import TrainConfig
from worker.training.demonstrations import _batched, add_oracle_demonstrations
from bc_ceiling import evaluate  # scripts/bc_ceiling.py: the clone on the fresh episodes
from worker.training.policy import FastPolicy
from worker.training.train import build_model, make_demo_buffer, make_env

DAGGER_SEED_OFFSET = 6_000_000


def labelled_rollouts(model, env, buffer, episodes: int, first_seed: int, beta: float, rng, joint_lead: str) -> tuple[int, int, float]:
    """Run the clone (the oracle with probability ``beta`` per step) and store each state with the oracle's label."""
    policy = FastPolicy(model)
    steps = successes = 0
    disagreement = []
    for i in range(episodes):
        obs, _ = env.reset(seed=first_seed + i)
        oracle = InsertionOracle(env, meeting="home", joint_lead=joint_lead, insertion="smooth")
        oracle.reset()
        done = False
        while not done:
            label = oracle.act()
            own = policy.predict(obs, deterministic=True)[0]
            disagreement.append(float(np.max(np.abs(own - label))))
            executed = label if rng.random() < beta else own
            next_obs, reward, terminated, truncated, info = env.step(executed)
            done = terminated or truncated
            infos = [{**info, "TimeLimit.truncated": bool(truncated and not terminated)}]
            buffer.add(_batched(obs), _batched(next_obs), np.asarray(label, dtype=np.float32)[None],
                       np.array([reward], dtype=np.float32), np.array([done]), infos)
            obs = next_obs
            steps += 1
        successes += bool(info["is_success"])
    return steps, successes, float(np.median(disagreement))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--action-space", default="joint_position")
    parser.add_argument("--clearance-mm", type=float, default=2.0)
    parser.add_argument("--demonstrations", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--episodes-per-round", type=int, default=25)
    parser.add_argument("--beta", type=float, default=0.0, help="probability of executing the oracle's action in a DAgger round")
    parser.add_argument("--steps", type=int, default=10_000, help="cloning steps after the demonstrations and after each round")
    parser.add_argument("--eval-episodes", type=int, default=50)
    parser.add_argument("--eval-every", type=int, default=2, help="evaluate after round 0 and every N rounds (and the last)")
    parser.add_argument("--seed", type=int, default=5_000_000, help="the fresh evaluation episodes' first seed")
    parser.add_argument("--joint-lead", default="full", choices=JOINT_LEADS)
    parser.add_argument("--joint-residual", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = TrainConfig(action_space=args.action_space, clearance_mm=args.clearance_mm, seed=0, preset="demos",
                         # sized for the demonstrations and every round's labelled episodes (the buffer's rows)
                         demonstrations=args.demonstrations + args.rounds * args.episodes_per_round, demo_batch_share=0.5, normalize_observations=True,
                         joint_residual=args.joint_residual)
    preset = config.resolved_preset()
    env = make_env(config, preset)
    model = build_model(config, preset, env, "cpu")
    buffer = make_demo_buffer(model, config, preset)
    model.attach_demonstrations(buffer)
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    stats = add_oracle_demonstrations(model, env, args.demonstrations, seed=0, buffer=buffer, meeting="home",
                                      joint_lead=args.joint_lead, insertion="smooth")
    print(f"{args.action_space}, {args.clearance_mm:g} mm, joint lead {args.joint_lead}, residual {args.joint_residual}: "
          f"{stats.successes}/{stats.episodes} demonstrations inserted ({stats.env_steps} env steps, "
          f"{time.perf_counter() - start:.0f} s)", flush=True)
    labelled = stats.env_steps
    for round_ in range(args.rounds + 1):
        if round_ > 0:
            t = time.perf_counter()
            steps, successes, disagreement = labelled_rollouts(
                model, env, buffer, args.episodes_per_round, DAGGER_SEED_OFFSET + 1000 * round_, args.beta, rng, args.joint_lead)
            labelled += steps
            print(f"  round {round_}: {args.episodes_per_round} clone episodes, {successes} inserted, {steps} states "
                  f"labelled (total {labelled}), median max|clone - oracle| {disagreement:.3f} "
                  f"({time.perf_counter() - t:.0f} s)", flush=True)
        t = time.perf_counter()
        loss = model.pretrain_bc(args.steps, preset.sac.batch_size)
        line = f"  after round {round_}: loss {loss:.2e} ({time.perf_counter() - t:.0f} s fit)"
        if round_ == 0 or round_ % args.eval_every == 0 or round_ == args.rounds:
            ended, physical, dist = evaluate(model, env, args.eval_episodes, args.seed)
            line += (f"; fresh episodes: inserted {ended}/{args.eval_episodes}, physical {physical}/{args.eval_episodes}, "
                     f"median final goal distance {dist:.1f} mm")
        print(line, flush=True)
    env.close()


if __name__ == "__main__":
    main()
