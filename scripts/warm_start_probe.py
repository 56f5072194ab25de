"""A probe: go on training a saved model file in another setting (e.g. a 2 mm policy at 0.5 mm
with ``physical_reward``), through the project's own ``train()``, and see whether the new setting's training moves it.

    .venv/bin/python scripts/warm_start_probe.py MODEL_ZIP OUT_DIR --clearance 0.5 --physical-reward \
        --total-timesteps 30000 [--seed 0] [--preset recipe] [--action-space joint_position] [--set key=value ...]

The run is the ``--preset`` run of those options (its demonstrations are made again, in the new setting); its
networks, observation statistics and entropy coefficient start from ``MODEL_ZIP`` (which must have the same
policy structure), its replay buffer empty. Its evaluations and checkpoints are the run's own (OUT_DIR). The
service's own form of this is a run's ``init_from_run`` (a fine-tune of another run's model, docs/TRAINING.md);
this script takes any model file, outside the service.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

import worker.training.train as training
from jobs.config import TrainConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--clearance", type=float, required=True)
    parser.add_argument("--physical-reward", action="store_true")
    parser.add_argument("--total-timesteps", type=int, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--preset", default="recipe")
    parser.add_argument("--action-space", default="joint_position")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=JSON", help="another run option")
    args = parser.parse_args()
    options = {k: json.loads(v) for k, v in (pair.split("=", 1) for pair in args.set)}
    config = TrainConfig(action_space=args.action_space, clearance_mm=args.clearance, seed=args.seed, preset=args.preset,
                         physical_reward=args.physical_reward, total_timesteps=args.total_timesteps, **options)
    build = training.build_model

    def warm_started(*a, **kw):
        model = build(*a, **kw)
        training.initialise_from(model, args.model)  # what a service run's init_from_run does
        print(f"warm start from {args.model}: ent_coef {float(torch.exp(model.log_ent_coef.detach())):.4g}", flush=True)
        return model

    training.build_model = warm_started
    result = training.train(config, args.out, on_progress=lambda s, t, e: print(f"episode {e}: {s}/{t} env steps", flush=True))
    print(json.dumps({"env_steps": result.env_steps, "best": result.best_success_rate,
                      "final": result.final_success_rate, "wall_s": round(result.wall_time_s)}))


if __name__ == "__main__":
    main()
