"""A study's report from a running service, for the docs: the report JSON, each panel's CSV, one figure per
panel drawn as the report view draws it, and a markdown table of the paper's claims with their verdicts.

    .venv/bin/python scripts/report_study.py 1 --url http://127.0.0.1:8765 --out docs/results/session6

Writes ``report.json``, ``<panel>.csv``, ``<panel>.png`` and ``claims.md`` under ``--out``. Needs matplotlib
for the figures (``pip install -e '.[plot]'``); without it the JSON, CSVs and table still come.
"""

from __future__ import annotations

import argparse
import json
import urllib.request
from pathlib import Path

SHORT = {"joint_position": "JP", "cartesian_impedance": "CI", "variable_impedance": "VCI"}
COLORS = {"joint_position": "#2f6fde", "cartesian_impedance": "#e8710a", "variable_impedance": "#1e8e3e"}


def get(url: str, raw: bool = False):
    with urllib.request.urlopen(url, timeout=120) as resp:
        body = resp.read()
    return body.decode() if raw else json.loads(body)


def _band(ax, x, mean, std, color, label):
    import numpy as np

    m = np.array([np.nan if v is None else v for v in mean], dtype=float)
    s = np.array([0.0 if v is None else v for v in std], dtype=float)
    ax.plot(x, m, color=color, label=label, marker="o" if len(x) < 12 else None)
    ax.fill_between(x, m - s, m + s, color=color, alpha=0.15)


def _by_clearance(items):
    return sorted({i["clearance_mm"] for i in items}, reverse=True)


def figures(report: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = report["panels"]
    title = lambda name: f"{p[name]['title']}: {p[name]['verdict']}"  # noqa: E731

    groups = p["learning"]["data"]["groups"]
    cls = _by_clearance(groups) or [2.0]
    fig, axes = plt.subplots(1, len(cls), figsize=(5.5 * len(cls), 3.6), squeeze=False)
    for ax, c in zip(axes[0], cls):
        for g in (g for g in groups if g["clearance_mm"] == c):
            _band(ax, g["env_steps"]["x"], g["env_steps"]["mean"], g["env_steps"]["std"], COLORS[g["action_space"]],
                  f"{SHORT[g['action_space']]} ({len(g['run_ids'])} seeds)")
        ax.set(title=f"{c:g} mm", xlabel="env steps", ylabel="physical success (evaluation)", ylim=(-0.02, 1.02))
        ax.legend(fontsize=8)
    fig.suptitle(title("learning"), fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "learning.png", dpi=110)
    plt.close(fig)

    d = p["disturbance"]["data"]
    edges = d.get("edges_mm", [])
    centers = [(a + b) / 2 for a, b in zip(edges, edges[1:])]
    cls = _by_clearance(d["groups"]) or [2.0]
    fig, axes = plt.subplots(1, len(cls), figsize=(5.5 * len(cls), 3.6), squeeze=False)
    for ax, c in zip(axes[0], cls):
        for g in (g for g in d["groups"] if g["clearance_mm"] == c):
            _band(ax, centers, [b["mean_duration"] for b in g["bins"]], [b["std_duration"] for b in g["bins"]],
                  COLORS[g["action_space"]], f"{SHORT[g['action_space']]} ({g['episodes']} episodes)")
        cap = max(d.get("caps") or [0])
        if cap:
            ax.axhline(cap, color="#999", lw=0.8, ls="--", label=f"step limit {cap}")
            ax.set_ylim(0, cap * 1.08)
        ax.set(title=f"{c:g} mm", xlabel="end-effector offset, mm (bin centre)", ylabel="episode duration, steps")
        ax.legend(fontsize=8)
    fig.suptitle(title("disturbance"), fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "disturbance.png", dpi=110)
    plt.close(fig)

    pts = p["peg_offset"]["data"]["points"]
    cls = _by_clearance(pts) or [2.0]
    fig, axes = plt.subplots(1, len(cls), figsize=(5.5 * len(cls), 3.6), squeeze=False)
    for ax, c in zip(axes[0], cls):
        for space in SHORT:
            mine = sorted((q for q in pts if q["clearance_mm"] == c and q["action_space"] == space), key=lambda q: q["offset_mm"])
            if mine:
                _band(ax, [q["offset_mm"] for q in mine], [q["mean_success"] for q in mine], [q["std_success"] for q in mine],
                      COLORS[space], SHORT[space])
        ax.set(title=f"{c:g} mm", xlabel="peg offset, mm", ylabel="physical success", ylim=(-0.02, 1.02))
        ax.legend(fontsize=8)
    fig.suptitle(title("peg_offset"), fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "peg_offset.png", dpi=110)
    plt.close(fig)

    q = p["q_desired"]["data"]
    if q.get("arms"):
        fig, axes = plt.subplots(1, len(q["arms"]), figsize=(5.5 * len(q["arms"]), 3.6), squeeze=False)
        for ax, arm in zip(axes[0], q["arms"]):
            for j, values in enumerate(arm["joints"]):
                ax.plot(q["steps"], values, label=f"q{j + 1}", lw=1.2)
            if q.get("window"):
                ax.axvspan(q["window"][0] + 1, q["window"][1], color="#e8710a", alpha=0.12, label="push")
            ax.set(title=f"arm {arm['arm']} ({'peg' if arm['arm'] == 0 else 'hole'}), run {q['run_id']}", xlabel="step",
                   ylabel="q_desired, rad")
            ax.legend(fontsize=7, ncol=4)
        fig.suptitle(f"{title('q_desired')} (push {q.get('disturbance_n') or 0:.1f} N)", fontsize=10)
        fig.tight_layout()
        fig.savefig(out / "q_desired.png", dpi=110)
        plt.close(fig)

    bars = p["transfer"]["data"]["bars"]
    fig, ax = plt.subplots(figsize=(5.0, 3.4))
    ax.bar([SHORT[b["action_space"]] for b in bars], [b["mean_success"] or 0.0 for b in bars],
           yerr=[b["std_success"] or 0.0 for b in bars], color=[COLORS[b["action_space"]] for b in bars], capsize=4)
    ax.set(ylim=(0, 1.02), ylabel="physical success", title="simulation: real_safe profile, 5% start deviation")
    fig.suptitle(title("transfer"), fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "transfer.png", dpi=110)
    plt.close(fig)


def claims_table(report: dict) -> str:
    rows = ["| panel | the paper's claim | verdict | why (this study's numbers) |", "|---|---|---|---|"]
    for name, panel in report["panels"].items():
        for c in panel["claims"]:
            rows.append(f"| {name} | {c['claim']} | **{c['verdict']}** | {c['why'].replace('|', '/')} |")
    return "\n".join(rows) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study", type=int)
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    report = get(f"{args.url}/api/studies/{args.study}/report")
    (args.out / "report.json").write_text(json.dumps(report, indent=1))
    for name in report["panels"]:
        (args.out / f"{name}.csv").write_text(get(f"{args.url}/api/studies/{args.study}/report/{name}.csv", raw=True))
    (args.out / "claims.md").write_text(claims_table(report))
    try:
        figures(report, args.out)
    except ImportError:
        print("matplotlib is missing (pip install -e '.[plot]'): no figures")
    s = report["study"]
    print(f"study {s['id']} ({s['definition']}): {s['status']}, runs {s['runs']}, evaluations {s['evaluations']}")
    print(claims_table(report))


if __name__ == "__main__":
    main()
