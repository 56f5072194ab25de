"""Training throughput: the project's training function vs a bare SB3 script, same config, same env.

Three loops, each from scratch with the same preset and seed, run ``--repeats`` times in alternating order
(bare, project no eval, project; then the reverse; ...) so that drift in the machine's speed (another process,
thermal state) falls on every loop alike; the figures are means over the repeats:
- ``bare``: ``build_model`` (the same SAC + HER construction) and ``model.learn`` with no callback;
- ``project, no eval``: ``worker.training.train.train`` with its hooks (metrics to a JSON-lines file,
  checkpoints on the preset's schedule, the stop check every step), evaluation pushed past the budget;
- ``project``: the same with the preset's evaluation schedule (deterministic test episodes cost env steps).

The goal (hooks cost <= 5%) is about the first ratio; evaluation is work a user asks for, and its cost is
printed beside it.

    .venv/bin/python bench/train_speed.py [--preset fast] [--steps 4000] [--repeats 2] [--checkpoint-every 20]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import torch

from jobs.config import TrainConfig
from worker.training.train import build_model, make_env, train


def bare(config: TrainConfig) -> tuple[float, float, int, int]:
    preset = config.resolved_preset()
    env = make_env(config, preset)
    model = build_model(config, preset, env, "cpu")
    start = time.perf_counter()
    model.learn(total_timesteps=preset.budget.total_timesteps)
    elapsed = time.perf_counter() - start
    env.close()
    return elapsed, elapsed, model.num_timesteps, int(model.gradient_steps_done)  # CountingSAC / DemoSAC: every recipe


def project(config: TrainConfig) -> tuple[float, float, int, int]:
    """(whole call, inside learn() with the hooks, env steps, gradient steps). The whole call adds the
    once-per-run work at the end: a final evaluation, a final checkpoint and the plain-model export."""
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        result = train(config, Path(tmp) / "run", device="cpu", torch_threads=1)
        elapsed = time.perf_counter() - start
    return elapsed, result.learn_wall_time_s, result.env_steps, result.gradient_steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="fast")
    parser.add_argument("--action-space", default="cartesian_impedance")
    parser.add_argument("--steps", type=int, default=4000, help="env steps per loop (learning starts as in the preset)")
    parser.add_argument("--checkpoint-every", type=int, default=None, help="epochs between checkpoints (default: the preset's)")
    parser.add_argument("--repeats", type=int, default=2, help="runs of each loop, in alternating order")
    args = parser.parse_args()
    torch.set_num_threads(1)
    overrides = {} if args.checkpoint_every is None else {"checkpoint_every_epochs": args.checkpoint_every}
    base = dict(action_space=args.action_space, clearance_mm=2.0, seed=0, preset=args.preset, total_timesteps=args.steps)
    with_eval = TrainConfig(**base, overrides=overrides)
    no_eval = TrainConfig(**base, overrides={**overrides, "eval_every_epochs": 10**9})
    preset = with_eval.resolved_preset()
    print(f"machine: {platform.machine()} python {platform.python_version()} torch {torch.__version__} (1 thread)")
    print(
        f"preset {args.preset}, {args.action_space}, {args.steps} env steps, learning_starts {preset.sac.learning_starts}, "
        f"eval every {preset.eval.every_epochs} epochs x {preset.eval.episodes} episodes, "
        f"checkpoint every {preset.checkpoint_every_epochs} epochs"
    )
    loops = (("bare", bare, no_eval), ("project, no eval", project, no_eval), ("project", project, with_eval))
    runs: dict[str, list[tuple[float, float, int, int]]] = {name: [] for name, _, _ in loops}
    print(f"{'run':<26}{'learn s':>9}{'env steps/s':>13}{'grad steps/s':>14}{'whole call s':>14}")
    for i in range(args.repeats):
        for name, fn, cfg in loops if i % 2 == 0 else loops[::-1]:
            total, learn, steps, grads = fn(cfg)
            runs[name].append((total, learn, steps, grads))
            print(f"{name + f' #{i + 1}':<26}{learn:>9.1f}{steps / learn:>13.1f}{grads / learn:>14.1f}{total:>14.1f}")
    print(f"{'mean over ' + str(args.repeats):<20}{'env steps/s':>13}{'grad steps/s':>14}{'vs bare':>9}{'whole, /s':>11}{'vs bare':>9}")
    rows, whole = {}, {}
    for name, _, _ in loops:
        rs = runs[name]
        rows[name] = sum(r[2] / r[1] for r in rs) / len(rs)
        whole[name] = sum(r[2] / r[0] for r in rs) / len(rs)
        grads = sum(r[3] / r[1] for r in rs) / len(rs)
        print(f"{name:<20}{rows[name]:>13.1f}{grads:>14.1f}{rows[name] / rows['bare']:>9.3f}{whole[name]:>11.1f}{whole[name] / whole['bare']:>9.3f}")
    ratio = rows["project, no eval"] / rows["bare"]
    print(
        f"hooks ratio (inside learn) {ratio:.3f} (goal >= 0.95): {'met' if ratio >= 0.95 else 'NOT met'}; "
        f"with evaluation {rows['project'] / rows['bare']:.3f}; whole calls {whole['project, no eval'] / whole['bare']:.3f}"
    )


if __name__ == "__main__":
    main()
