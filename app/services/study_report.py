"""A study's report, pure: the five panels of the paper's figures from a study's runs, series and evaluation
episodes, each with the paper's claims for it and a verdict computed from the data (docs/STUDIES.md).

Definitions (the report's, stated once):
- a run **converged** when its last evaluation's physical success rate is at least ``converged`` (0.9: the
  paper's "above 90%"); a group (action space x clearance) converged when the mean over its seeds of that last
  rate is at least ``converged`` (the paper counts Cartesian impedance at 0.5 mm, 1 seed of 4 at 100%, as not
  converging);
- an episode's **duration** (disturbance panel) is the step of its first insertion, or the run's step limit
  where it never inserts (a failure counts as the cap, as in the paper's 400-step episodes);
- **means** in the disturbance panel pool every episode of the group (disturbances x cycles x seeds, as the
  paper averages), with the population standard deviation; the peg-offset and transfer panels take each run's
  success rate and give the mean and population standard deviation over the group's runs (seeds);
- a verdict is ``pending`` while any of the jobs a claim needs is unfinished, failed or missing (``missing``
  says which), ``reproduced`` or ``refuted`` once they are all in, and ``shown`` for a claim that is not a
  comparison.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Iterable, Sequence

import numpy as np

from app.services.curves import mean_std_on_grid

SPACES = ("joint_position", "cartesian_impedance", "variable_impedance")
SHORT = {"joint_position": "JP", "cartesian_impedance": "CI", "variable_impedance": "VCI"}
CLAIMS = {
    "learning": [
        "At 2 mm, policies trained in all three action spaces converge (success above 90%).",
        "At 0.5 mm, only joint position control converges in the time frame.",
    ],
    "disturbance": [
        "All action spaces recover from external disturbances (push on the peg from step 10 to 40).",
        "Joint position control yields faster success (shorter episodes) than the Cartesian spaces.",
    ],
    "peg_offset": [
        "Success rates decrease with larger peg offsets and with the smaller clearance.",
        "Joint position control is the most robust to peg offsets, Cartesian impedance next, variable impedance last.",
    ],
    "q_desired": [
        "After the push begins, the policy changes its desired joint positions within a few steps: it reacts to "
        "the disturbance rather than relying on the controller alone.",
    ],
    "transfer": [
        "Cartesian impedance control transfers best to the safety-limited controllers.",
        "Joint position control does not keep up under the torque and velocity limits.",
    ],
}
TRANSFER_NOTE = ("The paper's transfer results are on two real Franka Panda arms; these are simulation runs with the "
                 "real_safe controller profile (1 kHz, torque, velocity and stiffness limits) and a 5% start deviation.")
UNFINISHED = ("queued", "running")


@dataclasses.dataclass(frozen=True)
class RunInfo:
    id: int
    action_space: str
    clearance_mm: float
    seed: int
    status: str
    max_episode_steps: int
    code: str | None = None  # provenance: the code's version


@dataclasses.dataclass(frozen=True)
class EvalInfo:
    id: int
    run_id: int
    panel: str
    status: str


def _ms(values: Sequence[float]) -> tuple[float | None, float | None]:
    if not len(values):
        return None, None
    a = np.asarray(values, dtype=float)
    return float(a.mean()), float(a.std())


def _group_key(run: RunInfo) -> tuple[str, float]:
    return run.action_space, float(run.clearance_mm)


def _claim(text: str, verdict: str, why: str) -> dict:
    return {"claim": text, "verdict": verdict, "why": why}


def _panel(panel: str, title: str, claims: list[dict], data: dict, missing: list[str], **extra) -> dict:
    verdicts = [c["verdict"] for c in claims]
    if "pending" in verdicts:
        verdict = "pending"
    elif "refuted" in verdicts:
        verdict = "refuted"
    elif verdicts and all(v == "shown" for v in verdicts):
        verdict = "shown"
    else:
        verdict = "reproduced"
    return {"panel": panel, "title": title, "claim": " ".join(c["claim"] for c in claims), "verdict": verdict,
            "claims": claims, "missing": missing, "data": data, **extra}


def _missing_runs(runs: Iterable[RunInfo]) -> list[str]:
    out = []
    for r in runs:
        if r.status in UNFINISHED:
            out.append(f"run {r.id} ({SHORT.get(r.action_space, r.action_space)}, {r.clearance_mm:g} mm, seed {r.seed}) is {r.status}")
        elif r.status != "succeeded":
            out.append(f"run {r.id} ({SHORT.get(r.action_space, r.action_space)}, {r.clearance_mm:g} mm, seed {r.seed}) {r.status}: rerun it")
    return out


# --- learning -----------------------------------------------------------------------------------


def learning_panel(runs: list[RunInfo], series: dict[int, dict[str, tuple[np.ndarray, np.ndarray]]], *,
                   converged: float, points: int = 100) -> dict:
    """Success vs env steps and vs epochs, mean +- std over seeds per action space and clearance; each run's
    last evaluation. ``series[run_id][x_axis] = (x, y)`` of the run's evaluation physical success rate."""
    groups: dict[tuple[str, float], list[RunInfo]] = {}
    for r in runs:
        groups.setdefault(_group_key(r), []).append(r)
    out_groups, finals = [], {}
    for (space, clearance), members in sorted(groups.items(), key=lambda kv: (SPACES.index(kv[0][0]) if kv[0][0] in SPACES else 9, -kv[0][1])):
        last = {}
        for r in members:
            y = series.get(r.id, {}).get("env_steps", (np.zeros(0), np.zeros(0)))[1]
            last[r.id] = float(y[-1]) if len(y) else None
        known = [v for v in last.values() if v is not None]
        mean, std = _ms(known)
        finals[(space, clearance)] = (mean, members)
        out_groups.append({
            "action_space": space, "clearance_mm": clearance, "run_ids": [r.id for r in members],
            "seeds": [r.seed for r in members],
            "env_steps": mean_std_on_grid([series.get(r.id, {}).get("env_steps", (np.zeros(0), np.zeros(0))) for r in members], points),
            "epoch": mean_std_on_grid([series.get(r.id, {}).get("epoch", (np.zeros(0), np.zeros(0))) for r in members], points),
            "final": {"per_run": last, "mean": mean, "std": std,
                      "converged_runs": sum(1 for v in known if v >= converged),
                      "converged": mean is not None and mean >= converged},
        })
    claims = [_learning_claim(CLAIMS["learning"][0], finals, 2.0, set(SPACES), converged),
              _learning_claim(CLAIMS["learning"][1], finals, 0.5, {"joint_position"}, converged)]
    return _panel("learning", "Success rate during training (Fig. 5)", claims,
                  {"metric": "eval/physical_success_rate", "converged_at": converged, "groups": out_groups},
                  _missing_runs(runs))


def _learning_claim(text: str, finals: dict, clearance: float, should: set[str], converged: float) -> dict:
    needed = {s: finals.get((s, clearance)) for s in SPACES}
    absent = [SHORT[s] for s, v in needed.items() if v is None]
    if absent:
        return _claim(text, "pending", f"the study has no {', '.join(absent)} runs at {clearance:g} mm")
    waiting = _missing_runs(r for _, members in needed.values() for r in members)
    if waiting:
        return _claim(text, "pending", f"{len(waiting)} of the runs at {clearance:g} mm not finished: " + "; ".join(waiting))
    did = {s for s, (mean, _) in needed.items() if mean is not None and mean >= converged}
    numbers = ", ".join(f"{SHORT[s]} {needed[s][0]:.2f}" if needed[s][0] is not None else f"{SHORT[s]} no evaluation"
                        for s in SPACES)
    verdict = "reproduced" if did == should else "refuted"
    return _claim(text, verdict, f"last evaluation, mean over seeds at {clearance:g} mm: {numbers} "
                                 f"(converged: >= {converged:g}; converged: {', '.join(SHORT[s] for s in SPACES if s in did) or 'none'})")


# --- evaluations: what is still missing ---------------------------------------------------------------


def missing_evaluations(runs: list[RunInfo], evals: list[EvalInfo], panel: str, applies) -> tuple[list[str], list[RunInfo]]:
    """What a panel still waits for, and the runs it applies to."""
    by_run = {e.run_id: e for e in evals if e.panel == panel}
    missing, members = [], []
    for r in runs:
        if not applies(r):
            continue
        members.append(r)
        e = by_run.get(r.id)
        if r.status != "succeeded":
            missing.extend(_missing_runs([r]))
        elif e is None:
            missing.append(f"run {r.id}'s {panel} evaluation was never queued")
        elif e.status in UNFINISHED:
            missing.append(f"evaluation {e.id} (run {r.id}) is {e.status}")
        elif e.status != "succeeded":
            missing.append(f"evaluation {e.id} (run {r.id}) {e.status}: queue it again")
    return missing, members


def _absent(spaces: set[str]) -> str | None:
    """The claims compare the three action spaces: what is missing for that, or None."""
    absent = [SHORT[s] for s in SPACES if s not in spaces]
    return f"the comparison needs all three action spaces; the study has no {', '.join(absent)} results" if absent else None


def _space_order(space: str) -> int:
    return SPACES.index(space) if space in SPACES else len(SPACES)


# --- disturbance ---------------------------------------------------------------------------------------


def duration(row: dict, cap: int) -> int:
    """The episode's duration: its first insertion's step, or ``cap`` (the step limit) if it never inserted."""
    first = row.get("first_success_step")
    return int(first) if first is not None else int(cap)


def bin_index(value: float, edges: Sequence[float]) -> int:
    """The bin of ``value`` among ``len(edges) - 1`` bins ``[edges[i], edges[i+1])``; past the last edge: the last
    bin; below the first: the first."""
    i = int(np.searchsorted(np.asarray(edges), value, side="right")) - 1
    return min(max(i, 0), len(edges) - 2)


def disturbance_panel(runs: list[RunInfo], evals: list[EvalInfo], episodes: dict[int, list[dict]], *, edges: Sequence[float],
                      recovered: float, applies=lambda r: True) -> dict:
    missing, members = missing_evaluations(runs, evals, "disturbance", applies)
    run_of = {r.id: r for r in members}
    rows = []  # one per episode: group, offset, duration, inserted
    for e in evals:
        if e.panel != "disturbance" or e.run_id not in run_of:
            continue
        r = run_of[e.run_id]
        for ep in episodes.get(e.id, []):
            rows.append((_group_key(r), ep.get("ee_offset_mm") or 0.0, duration(ep, r.max_episode_steps), bool(ep["success"]),
                         r.id))
    groups = []
    keys = sorted({k for k, *_ in rows}, key=lambda k: (_space_order(k[0]), -k[1]))
    stats = {}
    for key in keys:
        mine = [row for row in rows if row[0] == key]
        bins = []
        for i in range(len(edges) - 1):
            ds = [d for _, off, d, _, _ in mine if bin_index(off, edges) == i]
            offs = [off for _, off, _, _, _ in mine if bin_index(off, edges) == i]
            mean, std = _ms(ds)
            bins.append({"lo_mm": edges[i], "hi_mm": edges[i + 1], "episodes": len(ds), "mean_duration": mean,
                         "std_duration": std, "mean_offset_mm": _ms(offs)[0]})
        mean, std = _ms([d for _, _, d, _, _ in mine])
        inserted = float(np.mean([s for *_, s, _ in mine]))
        stats[key] = (mean, inserted)
        groups.append({"action_space": key[0], "clearance_mm": key[1], "run_ids": sorted({rid for *_, rid in mine}),
                       "episodes": len(mine), "mean_duration": mean, "std_duration": std, "inserted": inserted, "bins": bins})
    claims = _disturbance_claims(stats, missing, recovered)
    return _panel("disturbance", "Disturbance recovery: episode duration vs end-effector offset (Fig. 7a)", claims,
                  {"edges_mm": list(edges), "groups": groups, "caps": sorted({r.max_episode_steps for r in members})}, missing)


def _disturbance_claims(stats: dict, missing: list[str], recovered: float) -> list[dict]:
    texts = CLAIMS["disturbance"]
    if missing:
        why = f"{len(missing)} missing: " + "; ".join(missing[:5]) + (" ..." if len(missing) > 5 else "")
        return [_claim(t, "pending", why) for t in texts]
    if not stats:
        return [_claim(t, "pending", "no disturbance episodes") for t in texts]
    absent = _absent({s for s, _ in stats})
    if absent:
        return [_claim(t, "pending", absent) for t in texts]
    clearances = sorted({c for _, c in stats}, reverse=True)
    fails = [f"{SHORT.get(s, s)} {c:g} mm inserted {v[1]:.0%}" for (s, c), v in stats.items() if v[1] < recovered]
    rec = _claim(texts[0], "refuted" if fails else "reproduced",
                 (f"below {recovered:.0%} of disturbed episodes inserted: " + ", ".join(fails)) if fails else
                 "every action space and clearance inserted in " + ", ".join(f"{SHORT.get(s, s)} {c:g} mm {v[1]:.0%}" for (s, c), v in stats.items()))
    faster, why = True, []
    for c in clearances:
        jp = stats.get(("joint_position", c))
        others = [(s, stats[(s, c)]) for s in SPACES[1:] if (s, c) in stats]
        if jp is None or not others:
            faster = False
            why.append(f"{c:g} mm: joint position or the others missing")
            continue
        why.append(f"{c:g} mm: JP {jp[0]:.1f} steps vs " + ", ".join(f"{SHORT[s]} {v[0]:.1f}" for s, v in others))
        if not all(jp[0] < v[0] for _, v in others):
            faster = False
    return [rec, _claim(texts[1], "reproduced" if faster else "refuted", "mean duration, " + "; ".join(why))]


# --- peg offset ----------------------------------------------------------------------------------------


def _rate(rows: list[dict]) -> float:
    return float(np.mean([bool(r["physical_success"] if r.get("physical_success") is not None else r["success"]) for r in rows]))


def peg_offset_panel(runs: list[RunInfo], evals: list[EvalInfo], episodes: dict[int, list[dict]], applies=lambda r: True) -> dict:
    missing, members = missing_evaluations(runs, evals, "peg_offset", applies)
    run_of = {r.id: r for r in members}
    per: dict[tuple[str, float, float], dict[int, float]] = {}  # (space, clearance, offset) -> run -> rate
    for e in evals:
        if e.panel != "peg_offset" or e.run_id not in run_of:
            continue
        r = run_of[e.run_id]
        by_setting: dict[float, list[dict]] = {}
        for ep in episodes.get(e.id, []):
            by_setting.setdefault(float(ep["setting"]), []).append(ep)
        for setting, rows in by_setting.items():
            per.setdefault((r.action_space, float(r.clearance_mm), setting), {})[r.id] = _rate(rows)
    points = []
    for (space, clearance, offset), rates in sorted(per.items(), key=lambda kv: (_space_order(kv[0][0]), -kv[0][1], kv[0][2])):
        mean, std = _ms(list(rates.values()))
        points.append({"action_space": space, "clearance_mm": clearance, "offset_mm": offset, "runs": len(rates),
                       "run_ids": sorted(rates), "mean_success": mean, "std_success": std})
    claims = _peg_claims(points, missing)
    return _panel("peg_offset", "Success under peg-position uncertainty (Fig. 7b)", claims, {"points": points}, missing)


def _peg_claims(points: list[dict], missing: list[str]) -> list[dict]:
    texts = CLAIMS["peg_offset"]
    if missing or not points:
        why = (f"{len(missing)} missing: " + "; ".join(missing[:5])) if missing else "no peg-offset episodes"
        return [_claim(t, "pending", why) for t in texts]
    absent = _absent({p["action_space"] for p in points})
    if absent:
        return [_claim(t, "pending", absent) for t in texts]
    m = {(p["action_space"], p["clearance_mm"], p["offset_mm"]): p["mean_success"] for p in points}
    offsets = sorted({k[2] for k in m})
    clearances = sorted({k[1] for k in m})
    bad = []
    for s in {k[0] for k in m}:
        for c in clearances:
            vals = [m[(s, c, o)] for o in offsets if (s, c, o) in m]
            if any(b > a for a, b in zip(vals, vals[1:])):
                bad.append(f"{SHORT.get(s, s)} {c:g} mm rises with the offset ({', '.join(f'{v:.2f}' for v in vals)})")
        if len(clearances) > 1:
            lo, hi = clearances[0], clearances[-1]
            for o in offsets:
                if (s, lo, o) in m and (s, hi, o) in m and m[(s, lo, o)] > m[(s, hi, o)]:
                    bad.append(f"{SHORT.get(s, s)} at {o:g} mm offset: {lo:g} mm clearance {m[(s, lo, o)]:.2f} > {hi:g} mm {m[(s, hi, o)]:.2f}")
    flat = all(v == 0.0 for v in m.values()) or all(v == 1.0 for v in m.values())
    first = _claim(texts[0], "refuted" if bad or flat else "reproduced",
                   "; ".join(bad) if bad else ("every rate is the same (" + f"{next(iter(m.values())):.2f}): nothing decreases" if flat
                                               else "non-increasing in the offset at each clearance, and no higher at the smaller clearance"))
    overall = {s: float(np.mean([v for k, v in m.items() if k[0] == s])) for s in SPACES if any(k[0] == s for k in m)}
    order = ", ".join(f"{SHORT[s]} {v:.2f}" for s, v in overall.items())
    ok = overall["joint_position"] > overall["cartesian_impedance"] > overall["variable_impedance"]
    second = _claim(texts[1], "reproduced" if ok else "refuted",
                    f"mean success over offsets and clearances: {order}")
    return [first, second]


# --- q_desired -----------------------------------------------------------------------------------------


def q_desired_panel(runs: list[RunInfo], recording: dict | None, missing: list[str]) -> dict:
    """``recording``: one recorded disturbance episode of a joint-position run: ``run_id``, ``evaluation_id``,
    ``episode_id``, ``disturbance_n``, ``q_desired`` (T x 2 x 7) and ``disturbance_active`` (T)."""
    text = CLAIMS["q_desired"][0]
    if recording is None:
        why = "no recorded disturbance episode of a joint-position run yet" + (f" ({'; '.join(missing[:3])})" if missing else "")
        return _panel("q_desired", "Desired joint positions after a disturbance (Fig. 8)", [_claim(text, "pending", why)], {}, missing)
    q = np.asarray(recording["q_desired"], dtype=float)
    active = np.asarray(recording["disturbance_active"], dtype=bool)
    window = [int(np.argmax(active)), int(len(active) - np.argmax(active[::-1]))] if active.any() else None
    steps = np.arange(1, len(q) + 1)
    # How fast q_desired moves per step, before and during the push (rad per step, the largest joint).
    speed = np.r_[0.0, np.abs(np.diff(q, axis=0)).max(axis=(1, 2))] if len(q) else np.zeros(0)
    why = "a claim about how the policy reacts, shown by the trajectory"
    if window is not None and window[0] > 1:
        before = float(speed[1:window[0]].mean()) if window[0] > 1 else None
        during = float(speed[window[0]:window[1]].mean())
        why += f"; mean largest q_desired change per step: {before:.4f} rad before the push, {during:.4f} rad during it"
    data = {"run_id": recording["run_id"], "evaluation_id": recording["evaluation_id"], "episode_id": recording["episode_id"],
            "disturbance_n": recording.get("disturbance_n"), "steps": steps.tolist(), "window": window,
            "arms": [{"arm": arm, "joints": [q[:, arm, j].round(5).tolist() for j in range(q.shape[2])]} for arm in range(q.shape[1])]}
    return _panel("q_desired", "Desired joint positions after a disturbance (Fig. 8)", [_claim(text, "shown", why)], data, missing)


# --- transfer ------------------------------------------------------------------------------------------


def transfer_panel(runs: list[RunInfo], evals: list[EvalInfo], episodes: dict[int, list[dict]], applies=lambda r: True) -> dict:
    missing, members = missing_evaluations(runs, evals, "transfer", applies)
    run_of = {r.id: r for r in members}
    per: dict[str, dict[int, float]] = {}
    for e in evals:
        if e.panel == "transfer" and e.run_id in run_of and episodes.get(e.id):
            per.setdefault(run_of[e.run_id].action_space, {})[e.run_id] = _rate(episodes[e.id])
    bars = []
    for space in sorted(per, key=_space_order):
        mean, std = _ms(list(per[space].values()))
        bars.append({"action_space": space, "runs": len(per[space]), "run_ids": sorted(per[space]),
                     "clearances_mm": sorted({run_of[i].clearance_mm for i in per[space]}), "mean_success": mean, "std_success": std})
    texts = CLAIMS["transfer"]
    absent = _absent({b["action_space"] for b in bars})
    if missing or absent:
        why = (f"{len(missing)} missing: " + "; ".join(missing[:5])) if missing else absent
        claims = [_claim(t, "pending", why) for t in texts]
    else:
        m = {b["action_space"]: b["mean_success"] for b in bars}
        numbers = ", ".join(f"{SHORT[s]} {m[s]:.2f}" for s in SPACES)
        ci_best = m["cartesian_impedance"] > max(m["joint_position"], m["variable_impedance"])
        jp_last = m["joint_position"] < min(m["cartesian_impedance"], m["variable_impedance"])
        claims = [_claim(texts[0], "reproduced" if ci_best else "refuted", f"mean success over seeds: {numbers}"),
                  _claim(texts[1], "reproduced" if jp_last else "refuted", f"mean success over seeds: {numbers}")]
    return _panel("transfer", "Transfer to safety-limited control (Fig. 9; simulation here)", claims, {"bars": bars}, missing,
                  note=TRANSFER_NOTE)


# --- CSV --------------------------------------------------------------------------------------------


def panel_rows(panel: dict, code_of: dict[int, str | None]) -> tuple[list[str], list[list[Any]]]:
    """A panel's data as one flat table (``GET /api/studies/{id}/report/{panel}.csv``); ``code``: the code
    versions (provenance) of the runs behind each row."""

    def code(run_ids):
        return ";".join(sorted({code_of.get(i) or "unknown" for i in run_ids}))

    d = panel["data"]
    name = panel["panel"]
    if name == "learning":
        header = ["action_space", "clearance_mm", "x_axis", "x", "mean", "std", "n", "run_ids", "code"]
        rows = [[g["action_space"], g["clearance_mm"], axis, x, m, s, n, " ".join(map(str, g["run_ids"])), code(g["run_ids"])]
                for g in d.get("groups", []) for axis in ("env_steps", "epoch")
                for x, m, s, n in zip(g[axis]["x"], g[axis]["mean"], g[axis]["std"], g[axis]["n"])]
    elif name == "disturbance":
        header = ["action_space", "clearance_mm", "offset_lo_mm", "offset_hi_mm", "episodes", "mean_duration", "std_duration",
                  "mean_offset_mm", "run_ids", "code"]
        rows = [[g["action_space"], g["clearance_mm"], b["lo_mm"], b["hi_mm"], b["episodes"], b["mean_duration"], b["std_duration"],
                 b["mean_offset_mm"], " ".join(map(str, g["run_ids"])), code(g["run_ids"])] for g in d.get("groups", []) for b in g["bins"]]
    elif name == "peg_offset":
        header = ["action_space", "clearance_mm", "offset_mm", "runs", "mean_success", "std_success", "run_ids", "code"]
        rows = [[p["action_space"], p["clearance_mm"], p["offset_mm"], p["runs"], p["mean_success"], p["std_success"],
                 " ".join(map(str, p["run_ids"])), code(p["run_ids"])] for p in d.get("points", [])]
    elif name == "q_desired":
        header = ["step", "arm", "joint", "q_desired_rad", "disturbance_active", "run_id", "code"]
        window = d.get("window") or [0, 0]
        rows = [[step, a["arm"], j, v, window[0] < step <= window[1], d["run_id"], code([d["run_id"]])]
                for a in d.get("arms", []) for j, values in enumerate(a["joints"]) for step, v in zip(d["steps"], values)]
    else:
        header = ["action_space", "runs", "mean_success", "std_success", "run_ids", "code"]
        rows = [[b["action_space"], b["runs"], b["mean_success"], b["std_success"], " ".join(map(str, b["run_ids"])), code(b["run_ids"])]
                for b in d.get("bars", [])]
    return header, rows
