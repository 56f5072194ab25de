"""The paper's robustness studies on a locally trained run (`dualarm train`), with the same evaluation
function the worker's evaluation jobs use (worker/training/evaluation.py).

    .venv/bin/python scripts/robustness.py RUN_DIR [--checkpoint best] [--episodes 10] [--seed 5000000]
        [--forces 0,10,20,40] [--offsets 0,1,2,4]

Prints, per kind and setting: success rate (inserted at the episode's last step), mean first-insertion
step, and for disturbances the mean end-effector offset the push caused (vs the same episode unpushed).
"""

from __future__ import annotations

import argparse

from jobs.config import TrainConfig
from jobs.evaluation import EvaluationConfig
from worker.training.evaluation import evaluate, make_eval_env, summarize
from worker.training.probe import add_run_arguments, load_run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_arguments(parser, episodes=10)
    parser.add_argument("--forces", default="0,10,20,40")
    parser.add_argument("--offsets", default="0,1,2,4")
    args = parser.parse_args()
    run = load_run(args)
    model = run.model
    config = TrainConfig.model_validate(run.config)
    preset = config.resolved_preset()
    env = make_eval_env({**config.env_options(), "disturbance_n": 0.0, "peg_offset_mm": 0.0}, preset.env.max_episode_steps)
    print(f"run {args.run} ({args.checkpoint}, {model.num_timesteps} env steps); {args.episodes} episodes per setting from seed {args.seed}")
    print(f"{'kind':<12}{'setting':>9}{'success':>9}{'first insertion':>17}{'EE offset mm':>14}")
    studies = [("standard", []), ("disturbance", [float(v) for v in args.forces.split(",")]),
               ("peg_offset", [float(v) for v in args.offsets.split(",")]), ("transfer", [])]
    for kind, settings in studies:
        cfg = EvaluationConfig(run_id=1, kind=kind, settings=settings, episodes=args.episodes, seed=args.seed)
        results = []
        evaluate(model, env, cfg, on_episode=lambda r, rec, ref: results.append(r))
        for row in summarize(results, kind):
            first = row["mean_first_success_step"]
            off = row["mean_ee_offset_mm"]
            print(f"{kind:<12}{row['setting']:>9g}{row['success_rate']:>9.2f}{'-' if first is None else f'{first:.0f}':>17}{'-' if off is None else f'{off:.1f}':>14}", flush=True)
    env.close()


if __name__ == "__main__":
    main()
