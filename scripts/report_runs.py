"""Summarise training runs from their metrics files: a markdown table of evaluations and a plot.

    .venv/bin/python scripts/report_runs.py data/runs/RUN [RUN ...] [--every 5] [--plot out.png]

The plot needs matplotlib (``pip install -e '.[plot]'``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from jobs.artifacts import RunLayout
from worker.training.sinks import read_points


def evaluations(run: Path) -> list[dict]:
    points = read_points(RunLayout(run).metrics)
    by_step: dict[int, dict] = {}
    for p in points:
        if p.name in ("eval/success_rate", "eval/mean_episode_length", "train/gradient_steps"):
            row = by_step.setdefault(p.env_steps, {"env_steps": p.env_steps, "epoch": p.epoch, "wall_min": p.wall_time_s / 60})
            row[p.name] = p.value
    return [by_step[k] for k in sorted(by_step) if "eval/success_rate" in by_step[k]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--every", type=int, default=1, help="print every Nth evaluation (and always the last)")
    parser.add_argument("--plot", type=Path, help="write a PNG of eval success rate vs env steps")
    args = parser.parse_args()
    series = {}
    for run in args.runs:
        config = json.loads(RunLayout(run).config.read_text())["config"]
        config["overrides"] = {k: v for k, v in config.get("overrides", {}).items() if v is not None}
        rows = evaluations(run)
        series[run.name] = rows
        print(f"\n### {run.name}\n")
        print(f"config: `{json.dumps(config)}`\n")
        print("| env steps | epoch | gradient steps | wall min | eval success | mean eval length |")
        print("|---|---|---|---|---|---|")
        best = max((r["eval/success_rate"] for r in rows), default=float("nan"))
        for i, r in enumerate(rows):
            if i % args.every and i != len(rows) - 1:
                continue
            print(
                f"| {r['env_steps']} | {r['epoch']} | {int(r.get('train/gradient_steps', 0))} | {r['wall_min']:.1f} | "
                f"{r['eval/success_rate']:.2f} | {r.get('eval/mean_episode_length', float('nan')):.0f} |"
            )
        print(f"\nbest eval success {best:.2f}; evaluations: {len(rows)}")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(8, 4.5))
        for name, rows in series.items():
            ax.plot([r["env_steps"] for r in rows], [r["eval/success_rate"] for r in rows], label=name, linewidth=1.5)
        ax.set_xlabel("env steps")
        ax.set_ylabel("eval success rate (10 deterministic episodes)")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=110)
        print(f"\nplot: {args.plot}")


if __name__ == "__main__":
    main()
