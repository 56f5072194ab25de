"""Training throughput by network width and gradient steps per env step (the issue-13 throughput question).

The same SAC + HER construction as training (``build_model``), bare ``model.learn`` with no callback, one
torch thread, each variant from scratch on the same env and seed; variants run in alternating order over
``--repeats`` so that drift in the machine's speed falls on all alike. Prints env steps/s and gradient
steps/s per variant and the ratio to the fast preset (2 x 256, 1 gradient step per env step). Whether a
variant also *learns* as fast per env step is a learning result (docs/RESULTS.md), not measured here.

    .venv/bin/python bench/net_speed.py [--action-space joint_position] [--steps 3000] [--repeats 1]
"""

from __future__ import annotations

import argparse
import platform

import torch

from train_speed import bare  # bench/ is on the path when this file runs: the same bare loop, one definition

from jobs.config import TrainConfig

VARIANTS = (  # (label, overrides)
    ("2x256, 1 grad/step (fast)", {}),
    ("2x128, 1 grad/step", {"net_arch_pi": [128, 128], "net_arch_qf": [128, 128]}),
    ("2x64, 1 grad/step", {"net_arch_pi": [64, 64], "net_arch_qf": [64, 64]}),
    ("2x256, 1 grad/2 steps", {"train_freq": 2}),
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--action-space", default="joint_position")
    parser.add_argument("--steps", type=int, default=3000, help="env steps per variant (the first 1000 collect only)")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"machine: {platform.machine()} python {platform.python_version()} torch {torch.__version__} (1 thread)")
    print(f"{args.action_space}, 2 mm, fast preset, {args.steps} env steps per variant")
    results: dict[str, list[tuple[float, int, int]]] = {label: [] for label, _ in VARIANTS}
    for i in range(args.repeats):
        for label, overrides in VARIANTS if i % 2 == 0 else VARIANTS[::-1]:
            cfg = TrainConfig(action_space=args.action_space, clearance_mm=2.0, seed=0, preset="fast",
                              total_timesteps=args.steps, overrides={**overrides, "eval_every_epochs": 10**9})
            elapsed, _, steps, grads = bare(cfg)
            results[label].append((elapsed, steps, grads))
            s, n, g = results[label][-1]
            print(f"  {label:<28} #{i + 1}: {s:6.1f} s, {n / s:6.1f} env steps/s, {g / s:6.1f} grad steps/s", flush=True)
    base = None
    print(f"{'variant':<30}{'env steps/s':>12}{'grad steps/s':>14}{'vs fast':>9}")
    for label, _ in VARIANTS:
        rs = results[label]
        env_rate = sum(n / s for s, n, _ in rs) / len(rs)
        grad_rate = sum(g / s for s, _, g in rs) / len(rs)
        base = base or env_rate
        print(f"{label:<30}{env_rate:>12.1f}{grad_rate:>14.1f}{env_rate / base:>9.2f}")


if __name__ == "__main__":
    main()
