"""The learning report of sweeps, from a running service: per-run tables, CSVs and the learning-curve figure.

For every run of the given sweeps (through the REST API, so it works while they train):
- writes its evaluation series (``eval/*`` and the training-episode successes) as CSV under ``--out``;
- prints one markdown row: env steps and wall minutes to the first evaluation at >= ``--target`` (physical
  success), the best evaluation and where, the last, the share of evaluations at >= target after the first
  crossing ("held"), and the 50-episode evaluations of its best and final models where they exist;
- plots success vs env steps per action space, mean +- std over the seeds, one panel per clearance (the
  paper's learning-curve figure), to ``--out/learning_curves.png``.

    .venv/bin/python scripts/report_sweep.py 1 [2 ...] --url http://127.0.0.1:8765 --out docs/results/session4
    .venv/bin/python scripts/report_sweep.py --runs 3 4 --url ... --out ...      # runs that are not in a sweep

The 50-episode evaluations are shown as physical successes k/n with their Wilson 95% interval.

Needs matplotlib for the figure (``pip install -e '.[plot]'``); without it the tables and CSVs still come.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import textwrap
import urllib.request
from collections import defaultdict
from pathlib import Path

import numpy as np

from app.services.study_report import wilson
from jobs.config import RUN_IDENTITY, TrainConfig

SERIES = ("eval/success_rate", "eval/physical_success_rate", "eval/max_penetration_mm", "eval/mean_episode_length")
# per training episode: its success, and (the demonstration-aware SAC's) the policy's entropy and a fine-tune's
# action gap to its source
PER_EPISODE = ("train/episode_success", "train/policy_entropy", "train/source_action_gap")


def get(url: str, raw: bool = False):
    with urllib.request.urlopen(url, timeout=60) as resp:
        body = resp.read()
    return body.decode() if raw else json.loads(body)


def run_series(base: str, run_id: int) -> dict[str, list[tuple[int, float, float]]]:
    """name -> [(env_steps, value, wall_time_s)] from the full CSV of the run's series."""
    out: dict[str, list] = defaultdict(list)
    for row in csv.DictReader(io.StringIO(get(f"{base}/api/runs/{run_id}/metrics?format=csv", raw=True))):
        out[row["name"]].append((int(row["env_steps"]), float(row["value"]), float(row["wall_time_s"])))
    return out


def summarize(series: dict, target: float) -> dict:
    evals = series.get("eval/physical_success_rate") or series.get("eval/success_rate") or []
    inserted = dict((s, v) for s, v, _ in series.get("eval/success_rate", []))
    if not evals:
        return {"evals": 0}
    steps = np.array([s for s, _, _ in evals])
    values = np.array([v for _, v, _ in evals])
    walls = np.array([w for _, _, w in evals])
    crossing = np.flatnonzero(values >= target)
    first = int(crossing[0]) if len(crossing) else None
    best = int(np.argmax(values))
    train = series.get("train/episode_success", [])
    return {
        "evals": len(evals),
        "env_steps": int(steps[-1]),
        "wall_min": float(walls[-1]) / 60.0,
        "first_steps": int(steps[first]) if first is not None else None,
        "first_wall_min": float(walls[first]) / 60.0 if first is not None else None,
        "held": float(np.mean(values[first:] >= target)) if first is not None else None,
        "best": float(values[best]),
        "best_steps": int(steps[best]),
        "best_inserted": inserted.get(int(steps[best])),
        "last": float(values[-1]),
        "first_train_insertion": next((s for s, v, _ in train if v > 0), None),
        "train_insertions": int(sum(v for _, v, _ in train)),
        "max_penetration_mm": max((v for _, v, _ in series.get("eval/max_penetration_mm", [])), default=None),
    }


def fresh_evaluations(base: str, run_id: int) -> dict[str, dict]:
    """The 50-episode ``standard`` evaluations of the run's best and final models (the latest of each)."""
    out = {}
    for ev in get(f"{base}/api/runs/{run_id}/evaluations"):
        cfg = ev["config"]
        if ev["status"] == "succeeded" and cfg["kind"] == "standard" and ev.get("summary"):
            out[cfg.get("model", "auto")] = {**ev["summary"][0], "evaluation_id": ev["id"]}
    if "final" not in out and "latest" in out:  # a run stopped before its budget: its last checkpoint is its final model
        out["final"] = out["latest"]
    return out


def write_csv(path: Path, series: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["name", "env_steps", "value", "wall_time_s"])
        for name in (*SERIES, *PER_EPISODE):
            for s, v, t in series.get(name, []):
                w.writerow([name, s, f"{v:.6g}", f"{t:.1f}"])


def fmt(v, spec: str = ".2f", none: str = "-") -> str:
    return none if v is None else format(v, spec)


# The options recipe() describes in its own words (or that are the run's identity, budget or overrides).
_DESCRIBED = {*RUN_IDENTITY, "total_timesteps", "epochs", "overrides", "demonstrations", "curriculum", "demo_batch_share",
              "bc_weight", "q_filter", "bc_on_samples", "bc_pretrain_steps", "dagger_rounds", "dagger_episodes",
              "demo_starts", "critic_layer_norm", "normalize_observations", "joint_residual", "physical_reward", "terminate_on_press", "press_penalty",
              "init_from_run", "init_from_model", "init_optimizers", "actor_freeze_steps", "anchor_weight", "clearance_mm_start",
              "clearance_switch_at"}


def recipe(cfg: dict) -> str:
    """The method a run used beyond the plain recipe (docs/TRAINING.md), for its row and its curve."""
    parts = []
    if cfg.get("demonstrations"):
        parts.append(f"{cfg['demonstrations']} demonstrations")
    if cfg.get("curriculum", "none") != "none":
        parts.append(f"{cfg['curriculum']} curriculum")
    if cfg.get("demo_batch_share"):
        parts.append(f"own buffer {cfg['demo_batch_share']:g}")
    if cfg.get("bc_weight"):
        parts.append(f"BC {cfg['bc_weight']:g}" + ("" if cfg.get("q_filter", True) else " no Q-filter")
                     + (" on sampled actions" if cfg.get("bc_on_samples") else ""))
    if cfg.get("bc_pretrain_steps"):
        parts.append(f"BC pretraining {cfg['bc_pretrain_steps']}")
    if cfg.get("dagger_rounds"):
        parts.append(f"DAgger {cfg['dagger_rounds']} x {cfg.get('dagger_episodes', 25)} episodes")
    if cfg.get("demo_starts"):
        parts.append(f"demo starts {cfg['demo_starts']:g}")
    for key, label in (("critic_layer_norm", "LayerNorm"), ("normalize_observations", "standardised inputs")):
        if cfg.get(key):
            parts.append(label)
    if cfg.get("joint_residual") and cfg.get("action_space") == "joint_position":
        parts.append("residual joint actor")
    if cfg.get("physical_reward"):
        parts.append("physical reward")
    if cfg.get("terminate_on_press"):
        parts.append("episodes end at a press")
    if cfg.get("press_penalty"):
        parts.append(f"press penalty {cfg['press_penalty']:g}")
    if cfg.get("init_from_run") is not None:
        parts.append(f"fine-tune of run {cfg['init_from_run']} ({cfg.get('init_from_model', 'best')} model"
                     + (", its optimisers' state)" if cfg.get("init_optimizers") else ")"))
    if cfg.get("actor_freeze_steps"):
        parts.append(f"actor frozen {cfg['actor_freeze_steps']} gradient steps")
    if cfg.get("anchor_weight"):
        parts.append(f"anchored to its source {cfg['anchor_weight']:g}")
    if cfg.get("clearance_mm_start") is not None:
        parts.append(f"from {cfg['clearance_mm_start']:g} mm until inserted {cfg.get('clearance_switch_at', 0.9):g}")
    # Any other option away from its default (the env's start spread, a push, ...), as it is named: runs that
    # differ in it must not share a cell or a curve.
    fields = TrainConfig.model_fields
    for key in fields:
        if key not in _DESCRIBED and key in cfg and cfg[key] != fields[key].default:
            parts.append(f"{key} {cfg[key]}")
    overrides = {k: v for k, v in (cfg.get("overrides") or {}).items() if v is not None}
    if overrides:
        parts.append(", ".join(f"{k} {v}" for k, v in sorted(overrides.items())))
    return " + ".join(parts) or "plain"


def rate_with_interval(row: dict) -> str:
    """``physical k/n (lo-hi)`` of a 50-episode evaluation summary row."""
    n = int(row.get("episodes") or 0)
    k = int(round(float(row.get("physical_success_rate") or 0.0) * n))
    ci = wilson(k, n)
    if ci is None:
        return "no episodes"
    return f"{k}/{n} ({ci[0]:.2f}-{ci[1]:.2f})"


def run_count(seeds: list[int]) -> str:
    """How many runs of how many seeds (two runs of one seed, e.g. of other budgets, are not two seeds)."""
    n, k = len(seeds), len(set(seeds))
    return f"{n} seed{'s' if n > 1 else ''}" if n == k else f"{n} runs, {k} seed{'s' if k > 1 else ''}"


def curve_label(space: str, how: str, seeds: list[int]) -> str:
    """A curve's legend: its method and how many runs and seeds it averages."""
    return f"{space}, {how} ({run_count(seeds)})"


def plot(groups: dict, out: Path, target: float) -> None:
    """``groups``: per (action space, clearance, recipe), its runs' (seed, success series)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("(no matplotlib: no figure; pip install -e '.[plot]')")
        return
    clearances = sorted({c for _, c, _ in groups}, reverse=True)
    fig, axes = plt.subplots(1, len(clearances), figsize=(6.5 * len(clearances), 4.2), squeeze=False)
    for ax, clearance in zip(axes[0], clearances):
        for (space, c, how), seeded in sorted(groups.items()):
            if c != clearance:
                continue
            runs = [series for _, series in seeded]
            grid = sorted({s for r in runs for s, _, _ in r})
            curves = np.full((len(runs), len(grid)), np.nan)
            for i, r in enumerate(runs):
                xs = [s for s, _, _ in r]
                ys = [v for _, v, _ in r]
                inside = [g for g in grid if g <= xs[-1]]
                curves[i, : len(inside)] = np.interp(inside, xs, ys)
            mean, std = np.nanmean(curves, axis=0), np.nanstd(curves, axis=0)
            x = np.array(grid) / 1000.0
            # wrapped: a long recipe on one line would widen the legend past the axes and squeeze them
            label = textwrap.fill(curve_label(space, how, [seed for seed, _ in seeded]), 60)
            line = ax.plot(x, mean, label=label, ls="-" if how == "plain" else "--")[0]
            ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2)
        ax.axhline(target, color="grey", lw=0.8, ls="--")
        ax.set(title=f"{clearance:g} mm clearance", xlabel="env steps (thousands)", ylabel="eval physical success rate",
               ylim=(-0.03, 1.03))
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"figure: {out}")


def print_cells(cells: dict, target: float) -> None:
    """The issue's table: per action space, clearance and recipe, over its runs (and their seeds)."""
    print(f"\n| action space | clearance mm | recipe | runs (env steps run) | runs >= {target:.0%} | env steps to {target:.0%} "
          "(median, range) | wall min (median) | best eval (median, max) | 50 fresh episodes, best / final model "
          "(physical, per seed) | deepest penetration while inserted, of the inserted fresh episodes, mm |")
    print("|" + "---|" * 10)
    for (space, clearance, how), runs in sorted(cells.items(), key=lambda kv: (-kv[0][1], kv[0][0], kv[0][2])):
        crossed = sorted(r["first_steps"] for r in runs if r["first_steps"] is not None)
        steps = f"{int(np.median(crossed))} ({crossed[0]}-{crossed[-1]})" if crossed else "not reached"
        bests = [r["best"] for r in runs]
        fresh = "; ".join(
            " / ".join(fmt(r["fresh"][m].get("physical_success_rate")) if m in r["fresh"] else "-" for m in ("best", "final"))
            for r in runs)
        pen = [f[m].get("max_penetration_successes_mm") for r in runs for f in [r["fresh"]] for m in f]
        pen = [p for p in pen if p is not None]
        ran = ", ".join(f"{r['env_steps'] // 1000}k" for r in runs)
        print(f"| {space} | {clearance:g} | {how} | {run_count([r['seed'] for r in runs])} ({ran}) | "
              f"{len(crossed)} | {steps} | {np.median([r['wall_min'] for r in runs]):.0f} | "
              f"{np.median(bests):.2f}, {max(bests):.2f} | {fresh} | {fmt(max(pen) if pen else None, '.3f')} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweeps", nargs="*", type=int)
    parser.add_argument("--runs", nargs="+", type=int, default=[], help="run ids to report besides the sweeps' runs")
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--target", type=float, default=0.9)
    args = parser.parse_args()
    groups: dict[tuple[str, float, str], list] = defaultdict(list)  # per curve: its runs' (seed, series)
    table: dict[tuple[str, float, str], list] = defaultdict(list)  # per (action space, clearance, recipe): runs
    print("| run | action space | clearance | seed | recipe | env steps | wall min | first >= target (env steps, wall min) | "
          "best (at) | last | held | best / final, 50 fresh episodes: physical k/n (Wilson 95%) | deepest contact in its evaluations, mm (any links) | first training insertion |")
    print("|" + "---|" * 14)
    run_ids = [r for sweep_id in args.sweeps for r in get(f"{args.url}/api/sweeps/{sweep_id}")["run_ids"]] + args.runs
    for run_id in run_ids:
        run = get(f"{args.url}/api/runs/{run_id}")
        cfg = run["config"]
        series = run_series(args.url, run_id)
        write_csv(args.out / f"run{run_id}_{run['name']}.csv", series)
        s = summarize(series, args.target)
        if not s["evals"]:
            print(f"| {run_id} | {cfg['action_space']} | {cfg['clearance_mm']:g} | {cfg['seed']} | | {run['status']}, no evaluation yet |")
            continue
        how = recipe(cfg)
        groups[(cfg["action_space"], cfg["clearance_mm"], how)].append(
            (cfg["seed"], series.get("eval/physical_success_rate") or series["eval/success_rate"]))
        fresh = fresh_evaluations(args.url, run_id)
        table[(cfg["action_space"], cfg["clearance_mm"], how)].append(
            {**s, "seed": cfg["seed"], "fresh": fresh, "status": run["status"]})
        cells = " / ".join(rate_with_interval(fresh[m]) if m in fresh else "-" for m in ("best", "final"))
        first = f"{s['first_steps']}, {s['first_wall_min']:.1f}" if s["first_steps"] is not None else "not reached"
        print(f"| {run_id} | {cfg['action_space']} | {cfg['clearance_mm']:g} | {cfg['seed']} | {how} | {s['env_steps']} "
              f"({run['status']}) | {s['wall_min']:.1f} | {first} | {s['best']:.2f} ({s['best_steps']}) | {s['last']:.2f} | "
              f"{fmt(s['held'])} | {cells} | {fmt(s['max_penetration_mm'], '.3f')} | {s['first_train_insertion'] or 'none'} "
              f"({s['train_insertions']} episodes) |")
    print_cells(table, args.target)
    print("\nmean +- std over the runs that reached each point; a band narrows to one run where only one has")
    plot(groups, args.out / "learning_curves.png", args.target)


if __name__ == "__main__":
    main()
