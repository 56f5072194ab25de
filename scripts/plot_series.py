"""Learning curves that ``report_sweep.py`` saved as CSV, side by side in one figure and one table: runs of
different sessions (an ablation whose cells and references were run apart), each under a label of its own.

    .venv/bin/python scripts/plot_series.py --out docs/results/session31/ablation_jp_all.png \\
        --panel "seed 0" "the recipe=docs/results/session21/run1_....csv" "no LayerNorm=docs/results/...csv" \\
        --panel "seed 1" "the recipe=..." ...

Each ``--panel`` is a title and its curves, ``LABEL=CSV``; a label's text before `` (`` names its cell, which has
one colour in every panel (``"no LayerNorm (run 3)"`` and ``"no LayerNorm (run 4)"``). A curve is the evaluations' physical success (the
inserted share where a CSV has no physical series) against env steps, with a line at ``--target``. Per curve one
markdown row: the panel, the label, the first env steps at >= target, the share of evaluations at >= target from
there on ("held"), the best and the last evaluation, the training episodes that inserted. No service needed: the
CSVs alone.

Needs matplotlib for the figure (``pip install -e '.[plot]'``); without it the table still comes.
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

from report_sweep import fmt, summarize  # scripts/report_sweep.py: the same summary as its per-run rows


def read_series(path: Path) -> dict[str, list[tuple[int, float, float]]]:
    """A CSV of ``report_sweep.write_csv`` as its series: per metric name, (env steps, value, wall seconds)."""
    series: dict[str, list[tuple[int, float, float]]] = defaultdict(list)
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            series[row["name"]].append((int(row["env_steps"]), float(row["value"]), float(row["wall_time_s"])))
    return dict(series)


def parse_panel(values: list[str]) -> tuple[str, list[tuple[str, Path]]]:
    """``--panel TITLE LABEL=CSV ...`` as its title and (label, path) pairs; an error names what is wrong."""
    if len(values) < 2:
        raise argparse.ArgumentTypeError(f"--panel {' '.join(values)!r}: a title and at least one LABEL=CSV")
    title, curves = values[0], []
    for item in values[1:]:
        label, sep, path = item.rpartition("=")
        if not sep or not label or not path:
            raise argparse.ArgumentTypeError(f"--panel {title!r}: {item!r} is not LABEL=CSV")
        if not Path(path).is_file():
            raise argparse.ArgumentTypeError(f"--panel {title!r}: {path!r} ({label}) is not a file")
        curves.append((label, Path(path)))
    return title, curves


def table(panels: list[tuple[str, list[tuple[str, dict]]]], target: float) -> list[str]:
    rows = [f"| panel | curve | evaluations | first >= {target:g} (env steps) | held | best (at) | last | training episodes inserted |",
            "|---|---|---|---|---|---|---|---|"]
    for title, curves in panels:
        for label, series in curves:
            s = summarize(series, target)
            if not s["evals"]:
                rows.append(f"| {title} | {label} | 0 | - | - | - | - | - |")
                continue
            trained = len(series.get("train/episode_success", []))
            rows.append(f"| {title} | {label} | {s['evals']} (to {s['env_steps']}) | {fmt(s['first_steps'], 'd')} | "
                        f"{fmt(s['held'])} | {s['best']:.2f} ({s['best_steps']}) | {s['last']:.2f} | "
                        f"{s['train_insertions']}/{trained} |")
    return rows


def plot(panels: list[tuple[str, list[tuple[str, dict]]]], out: Path, target: float) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("(no matplotlib: no figure; pip install -e '.[plot]')")
        return
    fig, axes = plt.subplots(1, len(panels), figsize=(6.5 * len(panels), 4.2), squeeze=False)
    # one colour per cell in every panel: a label's text before " (" names the cell, what follows the run
    cells = list(dict.fromkeys(label.split(" (")[0] for _, curves in panels for label, _ in curves))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (title, curves) in zip(axes[0], panels, strict=True):
        for label, series in curves:
            evals = series.get("eval/physical_success_rate") or series.get("eval/success_rate") or []
            colour = colours[cells.index(label.split(" (")[0]) % len(colours)]
            ax.plot([s / 1000.0 for s, _, _ in evals], [v for _, v, _ in evals], marker=".", label=label, color=colour)
        ax.axhline(target, color="grey", lw=0.8, ls="--")
        # a CSV without the physical series plots its inserted share (say so where any curve does)
        inserted_only = any(not series.get("eval/physical_success_rate") for _, series in curves)
        ylabel = "eval physical success rate" + (" (inserted where not recorded)" if inserted_only else "")
        ax.set(title=title, xlabel="env steps (thousands)", ylabel=ylabel, ylim=(-0.03, 1.03))
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"figure: {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--panel", action="append", nargs="+", required=True, metavar="TITLE LABEL=CSV",
                        help="a panel's title, then its curves as LABEL=CSV (report_sweep.py's CSVs)")
    parser.add_argument("--out", type=Path, required=True, help="the figure (PNG)")
    parser.add_argument("--target", type=float, default=0.9)
    args = parser.parse_args()
    try:
        specs = [parse_panel(values) for values in args.panel]
    except argparse.ArgumentTypeError as e:
        parser.error(str(e))
    panels = [(title, [(label, read_series(path)) for label, path in curves]) for title, curves in specs]
    print("\n".join(table(panels, args.target)))
    plot(panels, args.out, args.target)


if __name__ == "__main__":
    main()
