"""A study's report from a running service, for the docs: the report JSON, each panel's CSV, one figure per
panel drawn as the report view draws it, and a markdown table of the paper's claims with their verdicts.

    .venv/bin/python scripts/report_study.py 1 --url http://127.0.0.1:8765 --out docs/results/session6
    .venv/bin/python scripts/report_study.py 1 --url http://127.0.0.1:8765 --clearance-mm 2 --out docs/results/paper-reduced
    .venv/bin/python scripts/report_study.py --recompute docs/results/session6/report.json

Writes ``report.json``, ``<panel>.csv``, ``<panel>.png`` and ``claims.md`` under ``--out``. Needs matplotlib
for the figures (``pip install -e '.[plot]'``); without it the JSON, CSVs and table still come.
``--clearance-mm`` (repeatable): the report of the study's runs at those clearances only (the API's
``?clearance_mm=``), a finished part of a study judged while the rest trains.

``--recompute``: the verdicts today's report code (``app.services.study_report``) gives on the data of a stored
report.json, printed as the claims table (and written to ``claims.md`` under ``--out``, where given). A stored
report keeps aggregates, not episodes: the inputs are rebuilt from them (each run's curve is its group's mean
curve ending in the run's own last evaluation; each bin's, point's and bar's episodes get its mean duration
or success), which is exact where every run of a group did the same (the stored 40k-step study: zeros).
"""

from __future__ import annotations

import argparse
import json
import textwrap
import urllib.request
from pathlib import Path

SHORT = {"joint_position": "JP", "cartesian_impedance": "CI", "variable_impedance": "VCI"}
COLORS = {"joint_position": "#2f6fde", "cartesian_impedance": "#e8710a", "variable_impedance": "#1e8e3e"}


def seeds_label(group: dict) -> str:
    """How many of a group's runs its curve holds: "2 seeds", or "1 of 2 seeds" while the others have no evaluation."""
    n, total = sum(1 for r in group["runs"] if r["last"] is not None), len(group["run_ids"])
    return f"{n} seed{'' if n == 1 else 's'}" if n == total else f"{n} of {total} seeds"


def get(url: str, raw: bool = False):
    with urllib.request.urlopen(url, timeout=120) as resp:
        body = resp.read()
    return body.decode() if raw else json.loads(body)


def _band(ax, x, mean, std, color, label, ci=None):
    """A line with its band: the intervals ``ci`` ([lo, hi] per point) where given, else mean +- std."""
    import numpy as np

    m = np.array([np.nan if v is None else v for v in mean], dtype=float)
    if ci is not None:
        lo = np.array([np.nan if c is None else c[0] for c in ci], dtype=float)
        hi = np.array([np.nan if c is None else c[1] for c in ci], dtype=float)
    else:
        s = np.array([0.0 if v is None else v for v in std], dtype=float)
        lo, hi = m - s, m + s
    ax.plot(x, m, color=color, label=label, marker="o" if len(x) < 12 else None)
    ax.fill_between(x, lo, hi, color=color, alpha=0.15)


def _by_clearance(items):
    return sorted({i["clearance_mm"] for i in items}, reverse=True)


def figures(report: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = report["panels"]
    scope = (report.get("scope") or {}).get("clearance_mm")
    part = "" if not scope else " (the " + " and ".join(f"{c:g} mm" for c in scope) + " runs)"
    # wrapped: a one-panel figure is narrower than the longest titles
    title = lambda name: "\n".join(textwrap.wrap(f"{p[name]['title']}{part}: {p[name]['verdict']}", 75))  # noqa: E731

    groups = p["learning"]["data"]["groups"]
    cls = _by_clearance(groups) or [2.0]
    fig, axes = plt.subplots(1, len(cls), figsize=(5.5 * len(cls), 3.6), squeeze=False)
    for ax, c in zip(axes[0], cls):
        drawn = [g for g in groups if g["clearance_mm"] == c and g["env_steps"]["x"]]
        for g in drawn:
            _band(ax, g["env_steps"]["x"], g["env_steps"]["mean"], g["env_steps"]["std"], COLORS[g["action_space"]],
                  f"{SHORT[g['action_space']]} ({seeds_label(g)})")
        ax.set(title=f"{c:g} mm", xlabel="env steps", ylabel="physical success (evaluation)", ylim=(-0.02, 1.02))
        if drawn:
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "no evaluations yet", ha="center", va="center", transform=ax.transAxes, color="grey")
    fig.suptitle(title("learning"), fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "learning.png", dpi=110)
    plt.close(fig)

    d = p["disturbance"]["data"]
    edges = d.get("edges_mm", [])
    centers = [(a + b) / 2 for a, b in zip(edges, edges[1:])]
    if edges and any(b.get("hi_mm", 0) is None for g in d["groups"] for b in g["bins"]):  # the open last bin
        centers.append(edges[-1] + (edges[-1] - edges[-2]) / 2 if len(edges) > 1 else edges[-1])
    cls = _by_clearance(d["groups"]) or [2.0]
    fig, axes = plt.subplots(1, len(cls), figsize=(5.5 * len(cls), 3.6), squeeze=False)
    for ax, c in zip(axes[0], cls):
        for g in (g for g in d["groups"] if g["clearance_mm"] == c):
            _band(ax, centers, [b["mean_duration"] for b in g["bins"]], [b["std_duration"] for b in g["bins"]],
                  COLORS[g["action_space"]], f"{SHORT[g['action_space']]} ({g['episodes']} episodes)",
                  ci=[b.get("mean_duration_ci") for b in g["bins"]] if "mean_duration_ci" in g["bins"][0] else None)
        cap = max(d.get("caps") or [0])
        if cap:
            ax.axhline(cap, color="#999", lw=0.8, ls="--", label=f"step limit {cap}")
            ax.set_ylim(0, cap * 1.08)
        ax.set(title=f"{c:g} mm", xlabel="end-effector offset, mm (bin centre; band: 95% interval)", ylabel="episode duration, steps")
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
                _band(ax, [q["offset_mm"] for q in mine], [q.get("success", q["mean_success"]) for q in mine],
                      [q["std_success"] for q in mine], COLORS[space], SHORT[space],
                      ci=[q["success_ci"] for q in mine] if "success_ci" in mine[0] else None)
        ax.set(title=f"{c:g} mm", xlabel="peg offset, mm (band: Wilson 95% interval)", ylabel="physical success", ylim=(-0.02, 1.02))
        ax.legend(fontsize=8)
    fig.suptitle(title("peg_offset"), fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "peg_offset.png", dpi=110)
    plt.close(fig)

    q = p["q_desired"]["data"]
    if q.get("arms"):
        fig, axes = plt.subplots(1, len(q["arms"]), figsize=(5.5 * len(q["arms"]), 3.6), squeeze=False)
        reference = {a["arm"]: a["joints"] for a in q.get("reference") or []}
        for ax, arm in zip(axes[0], q["arms"]):
            for j, values in enumerate(arm["joints"]):
                line, = ax.plot(q["steps"], values, label=f"q{j + 1}", lw=1.2)
                ref = (reference.get(arm["arm"]) or [None] * (j + 1))[j]
                if ref:  # the same start without the push, dashed (as the report view draws it)
                    ax.plot(range(1, len(ref) + 1), ref, color=line.get_color(), lw=0.8, ls="--", alpha=0.7)
            if q.get("window"):
                ax.axvspan(q["window"][0] + 1, q["window"][1], color="#e8710a", alpha=0.12, label="push")
            ax.set(title=f"arm {arm['arm']} ({'peg' if arm['arm'] == 0 else 'hole'}), run {q['run_id']}", xlabel="step",
                   ylabel="q_desired, rad")
            ax.legend(fontsize=7, ncol=4)
        fig.suptitle(f"{title('q_desired')} (push {q.get('disturbance_n') or 0:.1f} N; dashed: the same start without it)", fontsize=10)
        fig.tight_layout()
        fig.savefig(out / "q_desired.png", dpi=110)
        plt.close(fig)

    bars = p["transfer"]["data"]["bars"]
    fig, ax = plt.subplots(figsize=(5.0, 3.4))
    heights = [(b.get("success", b["mean_success"]) or 0.0) for b in bars]
    if all("success_ci" in b and b["success_ci"] for b in bars):
        yerr = [[h - b["success_ci"][0] for h, b in zip(heights, bars)], [b["success_ci"][1] - h for h, b in zip(heights, bars)]]
    else:
        yerr = [b["std_success"] or 0.0 for b in bars]
    ax.bar([SHORT[b["action_space"]] for b in bars], heights, yerr=yerr, color=[COLORS[b["action_space"]] for b in bars], capsize=4)
    ax.set(ylim=(0, 1.02), ylabel="physical success (Wilson 95%)", title="simulation proxy: real_safe profile, 5% start deviation")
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


def recompute(stored: dict) -> dict:
    """The panels today's report code makes from the aggregates of a stored report (see the module's doc)."""
    import numpy as np

    from app.services.study_report import (
        EvalInfo, RunInfo, disturbance_panel, judge_runs, learning_panel, peg_offset_panel, q_desired_panel, transfer_panel,
    )
    from jobs.study import ReportSettings

    spec = stored["study"]["spec"]
    settings = ReportSettings.model_validate(spec.get("report", {}))
    panels = stored["panels"]
    cap = max(panels["disturbance"]["data"].get("caps") or [400])
    eval_episodes = {e: int(v["episodes"]) * int(v.get("cycles", 1)) for e, v in spec.get("evaluations", {}).items() if v}
    runs, series = [], {}
    for g in panels["learning"]["data"]["groups"]:
        curve = g["env_steps"]
        reached = [(x, m) for x, m, n in zip(curve["x"], curve["mean"], curve["n"]) if n]
        for rid, seed in zip(g["run_ids"], g["seeds"]):
            runs.append(RunInfo(id=rid, action_space=g["action_space"], clearance_mm=g["clearance_mm"], seed=seed,
                                status="succeeded", max_episode_steps=cap, eval_episodes=10))
            y = [m for _, m in reached]
            # each run's own last evaluation: in "runs" (today's reports) or "final.per_run" (older ones)
            own = {str(r["run_id"]): r["last"] for r in g.get("runs", [])} or g["final"].get("per_run", {})
            last = own.get(str(rid), g["final"].get("mean"))
            if y and last is not None:
                y[-1] = last
            series[rid] = {"env_steps": (np.array([x for x, _ in reached], dtype=float), np.array(y, dtype=float))}
    evals, episodes, next_id = [], {}, [100_000]

    def add(panel: str, run_id: int, rows: list[dict]) -> None:
        eid = next((e.id for e in evals if e.panel == panel and e.run_id == run_id), None)
        if eid is None:
            eid = next_id[0] = next_id[0] + 1
            evals.append(EvalInfo(id=eid, run_id=run_id, panel=panel, status="succeeded"))
        episodes.setdefault(eid, []).extend(rows)

    def ep(setting: float, ok: bool, first=None, offset=None) -> dict:
        return {"setting": setting, "episode": 0, "success": ok, "physical_success": ok, "first_success_step": first,
                "ee_offset_mm": offset, "disturbance_n": None, "reference_success": None}

    for g in panels["disturbance"]["data"]["groups"]:
        ids = g["run_ids"]
        i = 0
        for b in g["bins"]:
            for _ in range(b["episodes"]):
                ok = b["mean_duration"] is not None and b["mean_duration"] < cap
                add("disturbance", ids[i % len(ids)], [ep(0.0, ok, round(b["mean_duration"]) if ok else None, b["mean_offset_mm"])])
                i += 1
    per_setting = eval_episodes.get("peg_offset", 10)
    for p in panels["peg_offset"]["data"]["points"]:
        k = int(round((p["mean_success"] or 0.0) * per_setting))
        for rid in p["run_ids"]:
            add("peg_offset", rid, [ep(p["offset_mm"], j < k) for j in range(per_setting)])
    per_run = eval_episodes.get("transfer", 10)
    for b in panels["transfer"]["data"]["bars"]:
        k = int(round((b["mean_success"] or 0.0) * per_run))
        for rid in b["run_ids"]:
            add("transfer", rid, [ep(0.0, j < k) for j in range(per_run)])
    only = {e: (v or {}).get("only", {}) for e, v in spec.get("evaluations", {}).items()}

    def applies(panel):
        return lambda r: all(getattr(r, key) in values for key, values in only.get(panel, {}).items())

    judged = judge_runs(runs, series, converged=settings.converged, converge_k=settings.converge_k)
    common = {"judged": judged, "budget_env_steps": settings.budget_env_steps}
    q = panels["q_desired"]["data"]
    recording = None
    if q.get("arms"):
        arr = np.stack([np.array(a["joints"]).T for a in q["arms"]], axis=1)  # steps x arms x joints
        active = np.zeros(len(q["steps"]), dtype=bool)
        if q.get("window"):
            active[q["window"][0]:q["window"][1]] = True
        recording = {"run_id": q["run_id"], "evaluation_id": q["evaluation_id"], "episode_id": q["episode_id"],
                     "disturbance_n": q.get("disturbance_n"), "q_desired": arr, "disturbance_active": active, "reference_q_desired": None}
    return {
        "learning": learning_panel(runs, series, converged=settings.converged, converge_k=settings.converge_k,
                                   budget_env_steps=settings.budget_env_steps,
                                   scope=(stored.get("scope") or {}).get("clearance_mm")),
        "disturbance": disturbance_panel(runs, evals, episodes, edges=settings.disturbance_bins_mm, recovered=settings.recovered,
                                         applies=applies("disturbance"), **common),
        "peg_offset": peg_offset_panel(runs, evals, episodes, applies=applies("peg_offset"), **common),
        "q_desired": q_desired_panel(runs, recording, [], **common),
        "transfer": transfer_panel(runs, evals, episodes, applies=applies("transfer"), **common),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study", type=int, nargs="?")
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--out", type=Path)
    parser.add_argument("--recompute", type=Path, help="a stored report.json: print today's verdicts on its data")
    parser.add_argument("--clearance-mm", type=float, action="append", default=[],
                        help="only the runs at this clearance (repeatable): a finished part of the study")
    args = parser.parse_args()
    if args.recompute is not None:
        panels = recompute(json.loads(args.recompute.read_text()))
        table = claims_table({"panels": panels})
        if args.out is not None:
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "claims.md").write_text(table)
        print(table)
        return
    if args.study is None or args.out is None:
        parser.error("give a study id and --out (or --recompute REPORT_JSON)")
    args.out.mkdir(parents=True, exist_ok=True)
    query = "".join(f"{'&' if i else '?'}clearance_mm={c:g}" for i, c in enumerate(args.clearance_mm))
    report = get(f"{args.url}/api/studies/{args.study}/report{query}")
    (args.out / "report.json").write_text(json.dumps(report, indent=1))
    for name in report["panels"]:
        (args.out / f"{name}.csv").write_text(get(f"{args.url}/api/studies/{args.study}/report/{name}.csv{query}", raw=True))
    (args.out / "claims.md").write_text(claims_table(report))
    try:
        figures(report, args.out)
    except ImportError:
        print("matplotlib is missing (pip install -e '.[plot]'): no figures")
    s = report["study"]
    print(f"study {s['id']} ({s['definition']}): {s['status']}, runs {s['runs']}, evaluations {s['evaluations']}"
          + (f"; this report: the runs at {', '.join(f'{c:g} mm' for c in args.clearance_mm)} ({len(report['scope']['run_ids'])})"
             if args.clearance_mm else ""))
    print(claims_table(report))


if __name__ == "__main__":
    main()
