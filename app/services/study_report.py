"""A study's report, pure: the five panels of the paper's figures from a study's runs, series and evaluation
episodes, each with the paper's claims for it and a verdict computed from the data (docs/STUDIES.md).

Definitions (the report's, stated once):
- every **success rate** is of physical insertions (inserted at the end, no contact deeper than the task
  allows) and comes with its Wilson 95% interval (``ci``, or ``<name>_ci`` where one object holds several
  rates), from the episodes it counts; aggregates over a group's runs (seeds) add the interquartile mean of
  the runs' rates with a stratified bootstrap interval (rliable);
- a run **converged** when its last ``converge_k`` training-time evaluations all reach ``converged`` (0.9:
  the paper's "above 90%"); a group (action space x clearance) converged when at least half its runs did (the
  paper counts Cartesian impedance at 0.5 mm, 1 seed of 4 at 100%, as not converging);
- a run is **qualified** to refute a learning claim when it converged or trained at least ``budget_env_steps``
  (the claim's budget): a run cut short is evidence of nothing but its budget;
- the robustness claims (disturbance, peg offset, q_desired, transfer) are the paper's about trained policies:
  their panels show every run's data, and judge on the **converged runs only** (``judged_on_runs``), saying how
  many of the evaluated runs that is;
- a run is **untrained** when no evaluation of it ever inserted: it has no best model, its robustness
  evaluations use its final model (and, not converged, it never counts for a robustness claim);
- **capped**: where a run's episodes are shorter than the scripted oracle needs to insert there (measured,
  ``jobs.oracle_steps``), its success is capped, and every claim on it says so;
- an episode's **duration** (disturbance panel) is the step of its first physical insertion, or the run's step
  limit where it has none (a failure counts as the cap, as in the paper's 400-step episodes);
- **recovery** (disturbance panel): of the starts whose undisturbed reference episode inserted, the share
  whose disturbed episode inserted too;
- two rates **differ** when their Wilson intervals do not overlap; two mean durations when their bootstrap
  intervals (scipy) do not; anything else is ``inconclusive``, with the intervals in its reason.

Verdicts: ``pending`` while a job a claim needs is unfinished, failed or missing (``missing`` says which);
``reproduced`` when the data shows the claim; ``refuted`` only when it shows the opposite with separated
intervals, on qualified (learning) or converged (robustness) runs; ``inconclusive`` otherwise, with why in numbers.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import warnings
from typing import Any, Iterable, Sequence

import numpy as np

from app.services.curves import mean_std_on_grid
from jobs.oracle_steps import cap_note
from jobs.vocabulary import SUCCESS_METRIC, UNFINISHED, VERDICTS, JobStatus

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
TRANSFER_NOTE = ("Simulation proxy (real_safe): the paper's transfer results are on two real Franka Panda arms; these are "
                 "simulation runs with the real_safe controller profile (1 kHz, torque, velocity and stiffness limits) and a "
                 "5% start deviation.")
REACTION_STEPS = 5  # q_desired: "within a few steps" of the push's start
BOOTSTRAP_REPS = 1000  # the report is computed per request: enough for two decimals of an interval


@dataclasses.dataclass(frozen=True)
class RunInfo:
    id: int
    action_space: str
    clearance_mm: float
    seed: int
    status: str
    max_episode_steps: int
    code: str | None = None  # provenance: the code's version
    eval_episodes: int = 10  # episodes per training-time evaluation (the run's preset)


@dataclasses.dataclass(frozen=True)
class EvalInfo:
    id: int
    run_id: int
    panel: str
    status: str
    model: dict | None = None  # which model it evaluated (worker.child.evaluated_model), None before it says


@dataclasses.dataclass(frozen=True)
class Judged:
    """A run as the claims see it."""

    converged: bool
    trained_env_steps: int
    untrained: bool  # no evaluation ever inserted

    def qualified(self, budget: int) -> bool:
        return self.converged or self.trained_env_steps >= budget


# --- intervals (libraries) ----------------------------------------------------------------------------


def wilson(k: int, n: int) -> list[float] | None:
    """The Wilson 95% interval of k successes in n episodes (scipy); None for no episode."""
    if n <= 0:
        return None
    from scipy.stats import binomtest

    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=0.95, method="wilson")
    return [round(float(ci.low), 4), round(float(ci.high), 4)]


def rate(k: int, n: int) -> dict:
    """``{"rate", "ci", "k", "n"}``: a success rate with its interval and the counts behind it."""
    return {"rate": (k / n) if n else None, "ci": wilson(k, n), "k": int(k), "n": int(n)}


@contextlib.contextmanager
def _seeded_arch():
    """rliable hands its ``random_state`` (the report's fixed seed: the same data, the same interval) to arch,
    which deprecates that keyword with a FutureWarning; the seeding itself still works."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="random_state is deprecated", category=FutureWarning)
        yield


def iqm(run_rates: Sequence[float]) -> dict:
    """The interquartile mean of the runs' rates with its stratified bootstrap 95% interval (rliable)."""
    return dict(_iqm(tuple(float(v) for v in run_rates)))


def probability_of_improvement(x: Sequence, y: Sequence) -> dict:
    """P(a run of x scores higher than a run of y), ties half, with its stratified bootstrap interval (rliable).
    ``x``, ``y``: runs x tasks (here the clearances), or one score per run; averaged over the tasks."""
    def matrix(a):
        m = np.asarray(a, dtype=float)
        return tuple(map(tuple, m.reshape(len(m), -1))) if m.size else ()
    return dict(_poi(matrix(x), matrix(y)))


# The report is recomputed on every request of a live page, and the bootstraps are its slowest part (about
# 0.2 s and 1 s each): the same rates give the same interval (a fixed seed), so they are computed once.
@functools.lru_cache(maxsize=4096)
def _iqm(run_rates: tuple[float, ...]) -> tuple:
    if not run_rates:
        return (("iqm", None), ("iqm_ci", None))
    from rliable import library, metrics

    scores = np.asarray(run_rates).reshape(-1, 1)  # runs x one task
    with _seeded_arch():
        point, interval = library.get_interval_estimates(
            {"x": scores}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=BOOTSTRAP_REPS,
            random_state=np.random.RandomState(0))
    lo, hi = interval["x"][:, 0]
    return (("iqm", round(float(point["x"][0]), 4)), ("iqm_ci", [round(float(lo), 4), round(float(hi), 4)]))


@functools.lru_cache(maxsize=4096)
def _poi(x: tuple[tuple[float, ...], ...], y: tuple[tuple[float, ...], ...]) -> tuple:
    if not x or not y:
        return (("poi", None), ("poi_ci", None))
    from rliable import library, metrics

    pair = [np.asarray(x), np.asarray(y)]
    with _seeded_arch():
        point, interval = library.get_interval_estimates(
            {"xy": pair}, metrics.probability_of_improvement, reps=BOOTSTRAP_REPS, random_state=np.random.RandomState(0))
    lo, hi = np.asarray(interval["xy"]).reshape(-1)[:2]
    return (("poi", round(float(np.asarray(point["xy"]).reshape(-1)[0]), 4)), ("poi_ci", [round(float(lo), 4), round(float(hi), 4)]))


def mean_ci(values: Sequence[float]) -> list[float] | None:
    """The bootstrap 95% interval of a mean (scipy); the value itself where every value is the same."""
    a = np.asarray(values, dtype=float)
    if not len(a):
        return None
    if np.all(a == a[0]):
        return [float(a[0]), float(a[0])]
    from scipy.stats import bootstrap

    res = bootstrap((a,), np.mean, n_resamples=BOOTSTRAP_REPS, confidence_level=0.95, method="percentile", random_state=0)
    return [round(float(res.confidence_interval.low), 3), round(float(res.confidence_interval.high), 3)]


def separated(a: list[float] | None, b: list[float] | None) -> int:
    """+1 where interval a lies wholly above b, -1 wholly below, 0 where they overlap (or one is missing)."""
    if a is None or b is None:
        return 0
    if a[0] > b[1]:
        return 1
    if a[1] < b[0]:
        return -1
    return 0


def _ci_text(ci: list[float] | None) -> str:
    return "-" if ci is None else f"{ci[0]:.2f}-{ci[1]:.2f}"


def _rate_text(r: dict) -> str:
    if not r["n"]:
        return "no episodes"
    return f"{r['k']}/{r['n']} ({_ci_text(r['ci'])})"


# --- shared pieces ------------------------------------------------------------------------------------------


def _ms(values: Sequence[float]) -> tuple[float | None, float | None]:
    """Mean and standard deviation; no deviation from a single value (one run is no spread over runs)."""
    if not len(values):
        return None, None
    a = np.asarray(values, dtype=float)
    return float(a.mean()), (float(a.std()) if len(a) > 1 else None)


def _group_key(run: RunInfo) -> tuple[str, float]:
    return run.action_space, float(run.clearance_mm)


def _claim(text: str, verdict: str, why: str, **data) -> dict:
    assert verdict in VERDICTS, verdict
    return {"claim": text, "verdict": verdict, "why": why, **data}


def _panel(panel: str, title: str, claims: list[dict], data: dict, missing: list[str], **extra) -> dict:
    # a claim outside the report's scope (``judged: False``) does not make the panel's verdict, unless no claim is in it
    verdicts = [c["verdict"] for c in claims if c.get("judged", True)] or ["inconclusive"]
    for v in ("pending", "refuted", "inconclusive"):
        if v in verdicts:
            verdict = v
            break
    else:
        verdict = "reproduced"
    return {"panel": panel, "title": title, "claim": " ".join(c["claim"] for c in claims), "verdict": verdict,
            "claims": claims, "missing": missing, "data": data, **extra}


def _missing_runs(runs: Iterable[RunInfo]) -> list[str]:
    out = []
    for r in runs:
        if r.status in UNFINISHED:
            out.append(f"run {r.id} ({SHORT.get(r.action_space, r.action_space)}, {r.clearance_mm:g} mm, seed {r.seed}) is {r.status}")
        elif r.status != JobStatus.SUCCEEDED:
            out.append(f"run {r.id} ({SHORT.get(r.action_space, r.action_space)}, {r.clearance_mm:g} mm, seed {r.seed}) {r.status}: rerun it")
    return out


def _space_order(space: str) -> int:
    return SPACES.index(space) if space in SPACES else len(SPACES)


def _absent(spaces: set[str]) -> str | None:
    """The claims compare the three action spaces: what is missing for that, or None."""
    absent = [SHORT[s] for s in SPACES if s not in spaces]
    return f"the comparison needs all three action spaces; the study has no {', '.join(absent)} results" if absent else None


def _qualification(run_ids: Iterable[int], judged: dict[int, Judged], budget: int) -> str | None:
    """Why these runs cannot refute a claim, or None when every one is qualified."""
    ids = sorted(set(run_ids))
    unq = [i for i in ids if i not in judged or not judged[i].qualified(budget)]
    if not unq:
        return None
    steps = [judged[i].trained_env_steps for i in unq if i in judged]
    return (f"{len(unq)} of {len(ids)} runs neither converged nor trained the claim's {_steps(budget)} env steps "
            f"(they got at most {_steps(max(steps, default=0))})")


def _steps(n: int) -> str:
    if n >= 1_000_000:
        return f"{n / 1e6:g}M"
    if n >= 1000:
        return f"{n / 1000:.0f}k"
    return str(n)


def cap_notes(runs: Iterable[RunInfo], profile: str = "sim") -> list[str]:
    """Where the runs' episodes are shorter than the oracle needs (``jobs.oracle_steps``): success is capped there."""
    notes = {cap_note(profile, r.action_space, r.clearance_mm, r.max_episode_steps) for r in runs}
    return sorted(n for n in notes if n)


def judge_runs(runs: list[RunInfo], series: dict[int, dict[str, tuple[np.ndarray, np.ndarray]]], *, converged: float,
               converge_k: int) -> dict[int, Judged]:
    out = {}
    for r in runs:
        x, y = series.get(r.id, {}).get("env_steps", (np.zeros(0), np.zeros(0)))
        last = np.asarray(y[-converge_k:], dtype=float)
        out[r.id] = Judged(converged=len(last) >= converge_k and bool(np.all(last >= converged)),
                           trained_env_steps=int(x[-1]) if len(x) else 0, untrained=not bool(np.any(np.asarray(y) > 0)))
    return out


# --- learning -----------------------------------------------------------------------------------


def learning_panel(runs: list[RunInfo], series: dict[int, dict[str, tuple[np.ndarray, np.ndarray]]], *,
                   converged: float, converge_k: int = 3, budget_env_steps: int = 4_000_000, points: int = 100,
                   scope: Sequence[float] | None = None) -> dict:
    """Success vs env steps and vs epochs, mean +- std over seeds per action space and clearance; per run its last
    ``converge_k`` evaluations (rates with intervals) and whether it converged. ``series[run_id][x_axis] = (x, y)``
    of the run's evaluation physical success rate. ``scope``: the clearances the report is restricted to (``runs``
    are theirs); a claim about another clearance is not judged."""
    judged = judge_runs(runs, series, converged=converged, converge_k=converge_k)
    groups: dict[tuple[str, float], list[RunInfo]] = {}
    for r in runs:
        groups.setdefault(_group_key(r), []).append(r)
    out_groups, stats = [], {}
    for (space, clearance), members in sorted(groups.items(), key=lambda kv: (_space_order(kv[0][0]), -kv[0][1])):
        per_run, last_rates, k_all, n_all = [], [], 0, 0
        for r in members:
            x, y = series.get(r.id, {}).get("env_steps", (np.zeros(0), np.zeros(0)))
            tail = [float(v) for v in np.asarray(y)[-converge_k:]]
            k = sum(int(round(v * r.eval_episodes)) for v in tail)
            n = len(tail) * r.eval_episodes
            k_all, n_all = k_all + k, n_all + n
            if len(y):
                last_rates.append(float(y[-1]))
            j = judged[r.id]
            per_run.append({"run_id": r.id, "seed": r.seed, "last": float(y[-1]) if len(y) else None,
                            "last_ci": wilson(int(round(float(y[-1]) * r.eval_episodes)), r.eval_episodes) if len(y) else None,
                            "last_k": tail, "last_k_rate": rate(k, n), "env_steps": j.trained_env_steps,
                            "converged": j.converged, "untrained": j.untrained})
        mean, std = _ms(last_rates)
        n_conv = sum(1 for r in members if judged[r.id].converged)
        pooled = rate(k_all, n_all)
        stats[(space, clearance)] = {"members": members, "converged_runs": n_conv, "pooled": pooled}
        out_groups.append({
            "action_space": space, "clearance_mm": clearance, "run_ids": [r.id for r in members],
            "seeds": [r.seed for r in members],
            "env_steps": mean_std_on_grid([series.get(r.id, {}).get("env_steps", (np.zeros(0), np.zeros(0))) for r in members], points),
            "epoch": mean_std_on_grid([series.get(r.id, {}).get("epoch", (np.zeros(0), np.zeros(0))) for r in members], points),
            "runs": per_run,
            "final": {"mean": mean, "std": std, "mean_ci": mean_ci(last_rates), **iqm(last_rates), "last_k": pooled["rate"], "last_k_ci": pooled["ci"],
                      "last_k_episodes": pooled["n"], "converged_runs": n_conv, "n_runs": len(members),
                      "converged": 2 * n_conv >= len(members) and n_conv > 0},
        })
    claims = [_learning_claim(CLAIMS["learning"][0], stats, judged, 2.0, set(SPACES), converged, converge_k, budget_env_steps, scope),
              _learning_claim(CLAIMS["learning"][1], stats, judged, 0.5, {"joint_position"}, converged, converge_k, budget_env_steps,
                              scope)]
    for claim, clearance in zip(claims, (2.0, 0.5)):
        notes = cap_notes(r for r in runs if float(r.clearance_mm) == clearance)
        if notes:
            claim["why"] += "; " + "; ".join(notes)
    return _panel("learning", "Success rate during training (Fig. 5)", claims,
                  {"metric": SUCCESS_METRIC, "converged_at": converged, "converge_k": converge_k,
                   "budget_env_steps": budget_env_steps, "groups": out_groups, "capped": cap_notes(runs)},
                  _missing_runs(runs))


def _space_status(st: dict, judged: dict[int, Judged], converged: float, budget: int) -> tuple[str, str]:
    """``converged`` / ``not converged`` (decided) / ``undecided``, and the numbers behind it."""
    members = st["members"]
    m, n_conv, pooled = len(members), st["converged_runs"], st["pooled"]
    text = f"{n_conv} of {m} runs converged, last evaluations {_rate_text(pooled)}"
    if n_conv > 0 and 2 * n_conv >= m:
        return "converged", text
    why_not = _qualification([r.id for r in members if not judged[r.id].converged], judged, budget)
    if why_not is not None:
        return "undecided", f"{text}; {why_not}"
    if pooled["ci"] is None or pooled["ci"][1] >= converged:
        return "undecided", f"{text}; its interval reaches {converged:g}"
    return "not converged", text


def scope_text(scope: Sequence[float]) -> str:
    return " and ".join(f"{c:g} mm" for c in sorted(scope, reverse=True))


def _learning_claim(text: str, stats: dict, judged: dict[int, Judged], clearance: float, should: set[str], converged: float,
                    converge_k: int, budget: int, scope: Sequence[float] | None = None) -> dict:
    if scope is not None and clearance not in scope:
        return _claim(text, "inconclusive", f"not judged: this report holds the runs at {scope_text(scope)} only", judged=False)
    needed = {s: stats.get((s, clearance)) for s in SPACES}
    waiting = _missing_runs(r for st in needed.values() if st is not None for r in st["members"])
    if waiting:
        return _claim(text, "pending", f"{len(waiting)} of the runs at {clearance:g} mm not finished: " + "; ".join(waiting))
    absent = [SHORT[s] for s, v in needed.items() if v is None]
    if absent:
        return _claim(text, "inconclusive", f"the study has no {', '.join(absent)} runs at {clearance:g} mm")
    status = {s: _space_status(needed[s], judged, converged, budget) for s in SPACES}
    numbers = "; ".join(f"{SHORT[s]}: {why}" for s, (_, why) in status.items())
    rule = f"(converged: the last {converge_k} evaluations >= {converged:g}, in at least half the runs) at {clearance:g} mm: "
    against = [s for s in SPACES if (s in should and status[s][0] == "not converged") or (s not in should and status[s][0] == "converged")]
    agrees = all((status[s][0] == "converged") == (s in should) and status[s][0] != "undecided" for s in SPACES)
    verdict = "refuted" if against else "reproduced" if agrees else "inconclusive"
    return _claim(text, verdict, rule + numbers, status={SHORT[s]: st for s, (st, _) in status.items()})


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
        if r.status != JobStatus.SUCCEEDED:
            missing.extend(_missing_runs([r]))
        elif e is None:
            missing.append(f"run {r.id}'s {panel} evaluation was never queued")
        elif e.status in UNFINISHED:
            missing.append(f"evaluation {e.id} (run {r.id}) is {e.status}")
        elif e.status != JobStatus.SUCCEEDED:
            missing.append(f"evaluation {e.id} (run {r.id}) {e.status}: queue it again")
    return missing, members


def _models(evals: list[EvalInfo], panel: str, run_ids: set[int]) -> list[dict]:
    """Which model each of the panel's evaluations used (its epoch and env steps), for the report to name."""
    return [{"evaluation_id": e.id, "run_id": e.run_id, **(e.model or {"used": None, "epoch": None, "env_steps": None})}
            for e in evals if e.panel == panel and e.run_id in run_ids]


def _physical(row: dict) -> bool:
    return bool(row["physical_success"] if row.get("physical_success") is not None else row["success"])


# --- the robustness panels: computed on every run, judged on the converged ones ----------------------------


def _converged_only(run_ids: Iterable[int], judged: dict[int, Judged]) -> tuple[set[int], str]:
    """The paper compares trained policies: the runs a robustness claim is judged on (the converged ones), and
    a sentence saying how many of the evaluated runs that is."""
    ids = sorted(set(run_ids))
    conv = {i for i in ids if i in judged and judged[i].converged}
    untrained = sum(1 for i in ids if i in judged and judged[i].untrained)
    text = f"judged on converged runs only: {len(conv)} of {len(ids)}"
    if untrained:
        text += f" ({untrained} never inserted in training: untrained, their final model evaluated)"
    return conv, text


def _annotate(claims: list[dict], *notes: str | None) -> list[dict]:
    extra = "; ".join(n for n in notes if n)
    for c in claims:
        if extra and c["verdict"] != "pending":
            c["why"] += "; " + extra
    return claims


# --- disturbance ---------------------------------------------------------------------------------------


def duration(row: dict, cap: int) -> int:
    """The episode's duration: its first insertion's step where it ended in a physical insertion, or ``cap``
    (the step limit) where it did not."""
    first = row.get("first_success_step")
    return int(first) if first is not None and _physical(row) else int(cap)


def bin_index(value: float, edges: Sequence[float]) -> int:
    """The bin of ``value`` among ``len(edges)`` bins: ``[edges[i], edges[i+1])`` and an open last one
    ``[edges[-1], inf)``; below the first edge: the first."""
    i = int(np.searchsorted(np.asarray(edges), value, side="right")) - 1
    return min(max(i, 0), len(edges) - 1)


def _disturbance_stats(rows: list[dict]) -> dict:
    durations = [row["duration"] for row in rows]
    known = [row for row in rows if row["reference"] is not None]
    with_ref = [row for row in known if row["reference"]]
    return {"mean": _ms(durations)[0], "std": _ms(durations)[1], "mean_ci": mean_ci(durations),
            "inserted": rate(sum(row["inserted"] for row in rows), len(rows)), "reference": rate(len(with_ref), len(known)),
            "recovery": rate(sum(row["inserted"] for row in with_ref), len(with_ref)),
            "reference_known": bool(rows) and len(known) == len(rows), "run_ids": sorted({row["run_id"] for row in rows})}


def disturbance_panel(runs: list[RunInfo], evals: list[EvalInfo], episodes: dict[int, list[dict]], *, edges: Sequence[float],
                      recovered: float, judged: dict[int, Judged] | None = None, budget_env_steps: int = 4_000_000,
                      applies=lambda r: True) -> dict:
    judged = judged or {}
    missing, members = missing_evaluations(runs, evals, "disturbance", applies)
    run_of = {r.id: r for r in members}
    rows = []  # one per episode
    for e in evals:
        if e.panel != "disturbance" or e.run_id not in run_of:
            continue
        r = run_of[e.run_id]
        for ep in episodes.get(e.id, []):
            rows.append({"key": _group_key(r), "offset": ep.get("ee_offset_mm") or 0.0, "duration": duration(ep, r.max_episode_steps),
                         "inserted": _physical(ep), "reference": ep.get("reference_success"), "run_id": r.id})
    groups = []
    for key in sorted({row["key"] for row in rows}, key=lambda k: (_space_order(k[0]), -k[1])):
        mine = [row for row in rows if row["key"] == key]
        bins = []
        for i in range(len(edges)):
            ds = [row["duration"] for row in mine if bin_index(row["offset"], edges) == i]
            offs = [row["offset"] for row in mine if bin_index(row["offset"], edges) == i]
            mean, std = _ms(ds)
            bins.append({"lo_mm": edges[i], "hi_mm": edges[i + 1] if i + 1 < len(edges) else None, "episodes": len(ds),
                         "mean_duration": mean, "std_duration": std, "mean_duration_ci": mean_ci(ds), "mean_offset_mm": _ms(offs)[0]})
        st = _disturbance_stats(mine)
        groups.append({"action_space": key[0], "clearance_mm": key[1], "run_ids": st["run_ids"], "episodes": len(mine),
                       "mean_duration": st["mean"], "std_duration": st["std"], "mean_duration_ci": st["mean_ci"],
                       "inserted": st["inserted"]["rate"], "inserted_ci": st["inserted"]["ci"],
                       "reference_inserted": st["reference"]["rate"], "reference_inserted_ci": st["reference"]["ci"],
                       "reference_known": st["reference_known"],
                       "recovered": st["recovery"]["rate"], "recovered_ci": st["recovery"]["ci"], "recovered_of": st["recovery"]["n"],
                       "bins": bins})
    conv, conv_text = _converged_only((row["run_id"] for row in rows), judged)
    stats = {key: _disturbance_stats([row for row in rows if row["key"] == key and row["run_id"] in conv])
             for key in sorted({row["key"] for row in rows if row["run_id"] in conv}, key=lambda k: (_space_order(k[0]), -k[1]))}
    claims = _disturbance_claims(stats, missing, recovered, bool(rows))
    capped = cap_notes(members)
    _annotate(claims, conv_text if rows else None, *capped)
    return _panel("disturbance", "Disturbance recovery: episode duration vs end-effector offset (Fig. 7a)", claims,
                  {"edges_mm": list(edges), "groups": groups, "caps": sorted({r.max_episode_steps for r in members}),
                   "capped": capped, "judged_on_runs": sorted(conv), "models": _models(evals, "disturbance", set(run_of))}, missing)


def _disturbance_claims(stats: dict, missing: list[str], recovered: float, any_rows: bool) -> list[dict]:
    """``stats``: per group, of the converged runs only."""
    texts = CLAIMS["disturbance"]
    if missing:
        why = f"{len(missing)} missing: " + "; ".join(missing[:5]) + (" ..." if len(missing) > 5 else "")
        return [_claim(t, "pending", why) for t in texts]
    if not any_rows:
        return [_claim(t, "inconclusive", "no disturbance episodes") for t in texts]
    if not stats:
        return [_claim(t, "inconclusive", "no converged run to judge") for t in texts]
    absent = _absent({s for s, _ in stats})
    if absent:
        return [_claim(t, "inconclusive", absent + " among the converged runs") for t in texts]
    # 1. recovery, judged against the undisturbed reference of each start
    parts, failing, undecided = [], [], []
    for (s, c), v in stats.items():
        name = f"{SHORT.get(s, s)} {c:g} mm"
        rec, ref = v["recovery"], v["reference"]
        if not v["reference_known"]:  # rows stored before the reference was: nothing to judge recovery against
            parts.append(f"{name}: no reference stored (inserted {_rate_text(v['inserted'])})")
            undecided.append(name)
        elif not rec["n"]:
            parts.append(f"{name}: no undisturbed reference inserted ({_rate_text(ref)}): nothing to recover to")
            undecided.append(name)
        else:
            parts.append(f"{name} recovered {_rate_text(rec)} of the starts whose reference inserted ({_rate_text(ref)})")
            if rec["ci"][1] < recovered:
                failing.append(name)
            elif rec["ci"][0] < recovered:
                undecided.append(name)
    why = f"recovered: >= {recovered:.0%}, by the interval; " + "; ".join(parts)
    if failing:
        first = _claim(texts[0], "refuted", f"{', '.join(failing)} below; " + why)
    elif undecided:
        first = _claim(texts[0], "inconclusive", f"undecided: {', '.join(undecided)}; " + why)
    else:
        first = _claim(texts[0], "reproduced", why)
    # 2. joint position faster, per clearance, by the mean durations' intervals
    verdicts, why2 = [], []
    for c in sorted({c for _, c in stats}, reverse=True):
        jp = stats.get(("joint_position", c))
        others = [(s, stats[(s, c)]) for s in SPACES[1:] if (s, c) in stats]
        if jp is None or not others:
            verdicts.append("inconclusive")
            why2.append(f"{c:g} mm: joint position or the others have no converged run")
            continue
        why2.append(f"{c:g} mm: JP {jp['mean']:.1f} ({_ci_text(jp['mean_ci'])}) vs "
                    + ", ".join(f"{SHORT[s]} {v['mean']:.1f} ({_ci_text(v['mean_ci'])})" for s, v in others))
        sides = [separated(jp["mean_ci"], v["mean_ci"]) for _, v in others]
        if not jp["inserted"]["k"] and not any(v["inserted"]["k"] for _, v in others):
            verdicts.append("inconclusive")
            why2[-1] += " (every duration is the step cap: no episode inserted)"
        elif all(side == -1 for side in sides):
            verdicts.append("reproduced")
        elif any(side == 1 for side in sides):
            verdicts.append("refuted")
        else:
            verdicts.append("inconclusive")
    v2 = "refuted" if "refuted" in verdicts else "reproduced" if all(v == "reproduced" for v in verdicts) else "inconclusive"
    return [first, _claim(texts[1], v2, "mean duration in steps (95% bootstrap interval), " + "; ".join(why2))]


# --- peg offset ----------------------------------------------------------------------------------------


def _peg_points(per: dict[tuple[str, float, float], dict[int, tuple[int, int]]], runs: set[int] | None = None) -> list[dict]:
    """One point per action space, clearance and offset: the episodes pooled over the runs (or those of ``runs``),
    with the rate's interval, the mean and std over runs and their IQM."""
    points = []
    for (space, clearance, offset), kn in sorted(per.items(), key=lambda kv: (_space_order(kv[0][0]), -kv[0][1], kv[0][2])):
        kn = {rid: v for rid, v in kn.items() if runs is None or rid in runs}
        if not kn:
            continue
        rates = [k / n for k, n in kn.values()]
        mean, std = _ms(rates)
        pooled = rate(sum(k for k, _ in kn.values()), sum(n for _, n in kn.values()))
        points.append({"action_space": space, "clearance_mm": clearance, "offset_mm": offset, "runs": len(kn),
                       "run_ids": sorted(kn), "mean_success": mean, "std_success": std, "mean_success_ci": mean_ci(rates), **_iqm_of(rates),
                       "success": pooled["rate"], "success_ci": pooled["ci"], "k": pooled["k"], "n": pooled["n"], "run_rates": rates})
    return points


def _iqm_of(rates: Sequence[float]) -> dict:
    """The IQM over runs under the names the robustness panels use (``mean_success``'s interval over seeds)."""
    out = iqm(rates)
    return {"iqm_success": out["iqm"], "iqm_success_ci": out["iqm_ci"]}


def peg_offset_panel(runs: list[RunInfo], evals: list[EvalInfo], episodes: dict[int, list[dict]], *,
                     judged: dict[int, Judged] | None = None, budget_env_steps: int = 4_000_000, applies=lambda r: True) -> dict:
    judged = judged or {}
    missing, members = missing_evaluations(runs, evals, "peg_offset", applies)
    run_of = {r.id: r for r in members}
    per: dict[tuple[str, float, float], dict[int, tuple[int, int]]] = {}  # (space, clearance, offset) -> run -> (k, n)
    for e in evals:
        if e.panel != "peg_offset" or e.run_id not in run_of:
            continue
        r = run_of[e.run_id]
        by_setting: dict[float, list[dict]] = {}
        for ep in episodes.get(e.id, []):
            by_setting.setdefault(float(ep["setting"]), []).append(ep)
        for setting, rows in by_setting.items():
            per.setdefault((r.action_space, float(r.clearance_mm), setting), {})[r.id] = (sum(map(_physical, rows)), len(rows))
    points = _peg_points(per)
    conv, conv_text = _converged_only((i for p in points for i in p["run_ids"]), judged)
    claims = _peg_claims(_peg_points(per, conv), missing, bool(points))
    _annotate(claims, conv_text if points else None, *cap_notes(members))
    return _panel("peg_offset", "Success under peg-position uncertainty (Fig. 7b)", claims,
                  {"points": points, "judged_on_runs": sorted(conv), "capped": cap_notes(members),
                   "models": _models(evals, "peg_offset", set(run_of))}, missing)


def _pool(points: list[dict]) -> dict:
    return rate(sum(p["k"] for p in points), sum(p["n"] for p in points))


def _runs_by_clearance(rates: dict[tuple[float, int], float]) -> list[list[float]]:
    """Runs x clearances (rliable's runs x tasks): each run's mean rate over its settings, a column per
    clearance, as many rows as the clearance with the fewest runs."""
    per: dict[float, dict[int, list[float]]] = {}
    for (c, rid), v in rates.items():
        per.setdefault(c, {}).setdefault(rid, []).append(v)
    columns = [[float(np.mean(v)) for _, v in sorted(per[c].items())] for c in sorted(per)]
    rows = min((len(col) for col in columns), default=0)
    return [[col[i] for col in columns] for i in range(rows)]


def _peg_claims(points: list[dict], missing: list[str], any_points: bool) -> list[dict]:
    """``points``: of the converged runs only."""
    texts = CLAIMS["peg_offset"]
    if missing:
        return [_claim(t, "pending", f"{len(missing)} missing: " + "; ".join(missing[:5])) for t in texts]
    if not any_points:
        return [_claim(t, "inconclusive", "no peg-offset episodes") for t in texts]
    if not points:
        return [_claim(t, "inconclusive", "no converged run to judge") for t in texts]
    absent = _absent({p["action_space"] for p in points})
    if absent:
        return [_claim(t, "inconclusive", absent + " among the converged runs") for t in texts]
    clearances = sorted({p["clearance_mm"] for p in points})
    # 1. the smallest offset against the largest, per space and clearance; the larger clearance against the smaller
    sides, parts = [], []
    for s in [s for s in SPACES if any(p["action_space"] == s for p in points)]:
        for c in clearances:
            at = {p["offset_mm"]: p for p in points if p["action_space"] == s and p["clearance_mm"] == c}
            if len(at) < 2:
                continue
            lo, hi = at[min(at)], at[max(at)]
            sides.append(separated(lo["success_ci"], hi["success_ci"]))
            parts.append(f"{SHORT[s]} {c:g} mm: {min(at):g} mm offset {_rate_text(_pool([lo]))} vs {max(at):g} mm {_rate_text(_pool([hi]))}")
        if len(clearances) > 1:
            wide = _pool([p for p in points if p["action_space"] == s and p["clearance_mm"] == clearances[-1]])
            narrow = _pool([p for p in points if p["action_space"] == s and p["clearance_mm"] == clearances[0]])
            sides.append(separated(wide["ci"], narrow["ci"]))
            parts.append(f"{SHORT[s]}: {clearances[-1]:g} mm clearance {_rate_text(wide)} vs {clearances[0]:g} mm {_rate_text(narrow)}")
    why1 = "; ".join(parts)
    if any(side == -1 for side in sides):
        first = _claim(texts[0], "refuted", "a rate rises with the offset or at the smaller clearance beyond its interval: " + why1)
    elif sides and all(side == 1 for side in sides) and len(clearances) < 2:
        # the offsets part holds, the clearance part has nothing to compare
        first = _claim(texts[0], "inconclusive", f"the offsets' part holds ({why1}); the clearance's part needs converged runs at "
                                                 f"two clearances (here {clearances[0]:g} mm only)")
    elif sides and all(side == 1 for side in sides):
        first = _claim(texts[0], "reproduced", why1)
    else:
        first = _claim(texts[0], "inconclusive", "intervals overlap: " + why1)
    # 2. the ranking JP > CI > VCI over every offset and clearance
    overall = {s: _pool([p for p in points if p["action_space"] == s]) for s in SPACES}
    run_scores = {s: _runs_by_clearance({(p["clearance_mm"], rid): rr for p in points if p["action_space"] == s
                                         for rid, rr in zip(p["run_ids"], p["run_rates"])}) for s in SPACES}
    pois = {f"{SHORT[a]}>{SHORT[b]}": probability_of_improvement(run_scores[a], run_scores[b])
            for a, b in (("joint_position", "cartesian_impedance"), ("cartesian_impedance", "variable_impedance"))}
    order = ", ".join(f"{SHORT[s]} {_rate_text(v)}" for s, v in overall.items())
    poi_text = ", ".join(f"P({k}) {v['poi']:.2f} ({_ci_text(v['poi_ci'])})" for k, v in pois.items() if v["poi"] is not None)
    pairs = [separated(overall["joint_position"]["ci"], overall["cartesian_impedance"]["ci"]),
             separated(overall["cartesian_impedance"]["ci"], overall["variable_impedance"]["ci"])]
    why2 = f"success over offsets and clearances: {order}; over runs: {poi_text}"
    if all(p == 1 for p in pairs):
        second = _claim(texts[1], "reproduced", why2, probability_of_improvement=pois)
    elif any(p == -1 for p in pairs):
        second = _claim(texts[1], "refuted", why2, probability_of_improvement=pois)
    else:
        second = _claim(texts[1], "inconclusive", "intervals overlap: " + why2, probability_of_improvement=pois)
    return [first, second]


# --- q_desired -----------------------------------------------------------------------------------------


MIN_PUSH_N = 20.0  # a push weaker than this may move nothing a policy could react to: it decides nothing
STEP_FLOOR_RAD = 1e-3  # below this, q_desired "moving" is numerical noise


def q_desired_panel(runs: list[RunInfo], recording: dict | None, missing: list[str], *, judged: dict[int, Judged] | None = None,
                    budget_env_steps: int = 4_000_000) -> dict:
    """``recording``: one recorded disturbance episode of a joint-position run: ``run_id``, ``evaluation_id``,
    ``episode_id``, ``disturbance_n``, ``q_desired`` (T x 2 x 7), ``disturbance_active`` (T), and
    ``reference_q_desired`` (T' x 2 x 7: the same start without the push; None where it was not stored).

    The test: the policy reacts when, within ``REACTION_STEPS`` of the push's start, its q_desired departs from
    the reference's by more than the reference's own largest step-to-step change over those steps (at least
    ``STEP_FLOOR_RAD``). Judged on a converged run and a push of at least ``MIN_PUSH_N``; ``pending`` while a
    joint-position disturbance evaluation is still missing (the episode with the largest push may change)."""
    judged = judged or {}
    text = CLAIMS["q_desired"][0]
    title = "Desired joint positions after a disturbance (Fig. 8)"
    if recording is None:
        if missing:
            why = f"no recorded disturbance episode of a joint-position run yet ({'; '.join(missing[:3])})"
            return _panel("q_desired", title, [_claim(text, "pending", why)], {}, missing)
        return _panel("q_desired", title, [_claim(text, "inconclusive", "the study recorded no disturbance episode of a "
                                                                          "joint-position run")], {}, missing)
    q = np.asarray(recording["q_desired"], dtype=float)
    active = np.asarray(recording["disturbance_active"], dtype=bool)
    window = [int(np.argmax(active)), int(len(active) - np.argmax(active[::-1]))] if active.any() else None
    steps = np.arange(1, len(q) + 1)
    ref = recording.get("reference_q_desired")
    ref = None if ref is None else np.asarray(ref, dtype=float)
    data = {"run_id": recording["run_id"], "evaluation_id": recording["evaluation_id"], "episode_id": recording["episode_id"],
            "disturbance_n": recording.get("disturbance_n"), "steps": steps.tolist(), "window": window,
            "arms": [{"arm": arm, "joints": [q[:, arm, j].round(5).tolist() for j in range(q.shape[2])]} for arm in range(q.shape[1])]}
    if ref is not None:
        data["reference"] = [{"arm": arm, "joints": [ref[:, arm, j].round(5).tolist() for j in range(ref.shape[2])]} for arm in range(ref.shape[1])]
    force = float(recording.get("disturbance_n") or 0.0)
    push = f"push of {force:.1f} N"
    run_id = recording["run_id"]
    trained = run_id in judged and judged[run_id].converged
    if missing:
        claim = _claim(text, "pending", f"{len(missing)} missing: " + "; ".join(missing[:3]))
    elif window is None:
        claim = _claim(text, "inconclusive", f"the recorded episode has no push ({push})")
    elif ref is None:
        claim = _claim(text, "inconclusive", "the undisturbed reference of the recorded episode was not stored (recorded before it was)")
    elif min(len(q), len(ref)) < window[0] + REACTION_STEPS + 1:
        claim = _claim(text, "inconclusive", f"the episode or its reference ended within {REACTION_STEPS} steps of the push's start")
    else:
        start, end = window[0], window[0] + REACTION_STEPS
        variation = max(float(np.abs(np.diff(ref[start:end + 1], axis=0)).max()), STEP_FLOOR_RAD)
        departure = float(np.abs(q[start:end] - ref[start:end]).max())
        numbers = (f"{push}; within {REACTION_STEPS} steps of its start q_desired departs from the undisturbed reference's by "
                   f"{departure:.4f} rad at most, against the reference's own largest step-to-step change there of {variation:.4f} rad")
        data["reaction"] = {"departure_rad": departure, "reference_variation_rad": variation, "steps": REACTION_STEPS}
        if not trained:
            claim = _claim(text, "inconclusive", numbers + f"; run {run_id} did not converge: the claim is about a trained policy")
        elif departure > variation:
            claim = _claim(text, "reproduced", numbers)
        elif force < MIN_PUSH_N:
            claim = _claim(text, "inconclusive", numbers + f"; a push below {MIN_PUSH_N:g} N decides nothing")
        else:
            claim = _claim(text, "refuted", numbers)
    return _panel("q_desired", title, [claim], data, missing)


# --- transfer ------------------------------------------------------------------------------------------


def _transfer_bars(per: dict[str, dict[int, tuple[int, int]]], clearance_of: dict[int, float], runs: set[int] | None = None) -> list[dict]:
    bars = []
    for space in sorted(per, key=_space_order):
        kn = {rid: v for rid, v in per[space].items() if runs is None or rid in runs}
        if not kn:
            continue
        rates = [k / n for k, n in kn.values()]
        mean, std = _ms(rates)
        pooled = rate(sum(k for k, _ in kn.values()), sum(n for _, n in kn.values()))
        bars.append({"action_space": space, "runs": len(kn), "run_ids": sorted(kn),
                     "clearances_mm": sorted({clearance_of[i] for i in kn}), "mean_success": mean, "std_success": std,
                     "mean_success_ci": mean_ci(rates), **_iqm_of(rates), "success": pooled["rate"], "success_ci": pooled["ci"], "k": pooled["k"], "n": pooled["n"],
                     "run_rates": rates})
    return bars


def transfer_panel(runs: list[RunInfo], evals: list[EvalInfo], episodes: dict[int, list[dict]], *,
                   judged: dict[int, Judged] | None = None, budget_env_steps: int = 4_000_000, applies=lambda r: True) -> dict:
    judged = judged or {}
    missing, members = missing_evaluations(runs, evals, "transfer", applies)
    run_of = {r.id: r for r in members}
    per: dict[str, dict[int, tuple[int, int]]] = {}
    for e in evals:
        if e.panel == "transfer" and e.run_id in run_of and episodes.get(e.id):
            rows = episodes[e.id]
            per.setdefault(run_of[e.run_id].action_space, {})[e.run_id] = (sum(map(_physical, rows)), len(rows))
    clearance_of = {r.id: r.clearance_mm for r in members}
    bars = _transfer_bars(per, clearance_of)
    conv, conv_text = _converged_only((i for b in bars for i in b["run_ids"]), judged)
    judged_bars = _transfer_bars(per, clearance_of, conv)
    texts = [f"{t} (simulation proxy: real_safe)" for t in CLAIMS["transfer"]]
    if missing:
        claims = [_claim(t, "pending", f"{len(missing)} missing: " + "; ".join(missing[:5])) for t in texts]
    elif not bars:
        claims = [_claim(t, "inconclusive", "no transfer episodes") for t in texts]
    elif _absent({b["action_space"] for b in judged_bars}):
        claims = [_claim(t, "inconclusive", _absent({b["action_space"] for b in judged_bars}) + " among the converged runs") for t in texts]
    else:
        m = {b["action_space"]: b for b in judged_bars}
        pois = {f"{SHORT[a]}>{SHORT[b]}": probability_of_improvement(m[a]["run_rates"], m[b]["run_rates"])
                for a, b in (("cartesian_impedance", "joint_position"), ("cartesian_impedance", "variable_impedance"),
                             ("variable_impedance", "joint_position"))}
        numbers = (", ".join(f"{SHORT[s]} {_rate_text(_pool([m[s]]))}" for s in SPACES) + "; over runs: "
                   + ", ".join(f"P({k}) {v['poi']:.2f} ({_ci_text(v['poi_ci'])})" for k, v in pois.items()))
        jp, ci, vci = (m[s]["success_ci"] for s in SPACES)

        def verdict(sides: list[int]) -> str:
            return "reproduced" if all(s == 1 for s in sides) else "refuted" if any(s == -1 for s in sides) else "inconclusive"

        claims = [_claim(texts[0], verdict([separated(ci, jp), separated(ci, vci)]), numbers, probability_of_improvement=pois),
                  _claim(texts[1], verdict([separated(ci, jp), separated(vci, jp)]), numbers, probability_of_improvement=pois)]
    capped = cap_notes(members, "real_safe")
    _annotate(claims, conv_text if bars else None, *capped)
    return _panel("transfer", "Transfer to safety-limited control (Fig. 9; simulation proxy: real_safe)", claims,
                  {"bars": bars, "judged_on_runs": sorted(conv), "models": _models(evals, "transfer", set(run_of)), "capped": capped},
                  missing, note=TRANSFER_NOTE)


# --- CSV --------------------------------------------------------------------------------------------


def panel_rows(panel: dict, code_of: dict[int, str | None]) -> tuple[list[str], list[list[Any]]]:
    """A panel's data as one flat table (``GET /api/studies/{id}/report/{panel}.csv``); ``code``: the code
    versions (provenance) of the runs behind each row."""

    def code(run_ids):
        return ";".join(sorted({code_of.get(i) or "unknown" for i in run_ids}))

    def lo_hi(ci):
        return (None, None) if ci is None else (ci[0], ci[1])

    d = panel["data"]
    name = panel["panel"]
    if name == "learning":
        header = ["action_space", "clearance_mm", "x_axis", "x", "mean", "std", "n", "run_ids", "code"]
        rows = [[g["action_space"], g["clearance_mm"], axis, x, m, s, n, " ".join(map(str, g["run_ids"])), code(g["run_ids"])]
                for g in d.get("groups", []) for axis in ("env_steps", "epoch")
                for x, m, s, n in zip(g[axis]["x"], g[axis]["mean"], g[axis]["std"], g[axis]["n"])]
    elif name == "disturbance":
        header = ["action_space", "clearance_mm", "offset_lo_mm", "offset_hi_mm", "episodes", "mean_duration", "std_duration",
                  "mean_duration_ci_low", "mean_duration_ci_high", "mean_offset_mm", "run_ids", "code"]
        rows = [[g["action_space"], g["clearance_mm"], b["lo_mm"], b["hi_mm"], b["episodes"], b["mean_duration"], b["std_duration"],
                 *lo_hi(b["mean_duration_ci"]), b["mean_offset_mm"], " ".join(map(str, g["run_ids"])), code(g["run_ids"])]
                for g in d.get("groups", []) for b in g["bins"]]
    elif name == "peg_offset":
        header = ["action_space", "clearance_mm", "offset_mm", "runs", "episodes", "success", "success_ci_low", "success_ci_high",
                  "mean_success", "std_success", "run_ids", "code"]
        rows = [[p["action_space"], p["clearance_mm"], p["offset_mm"], p["runs"], p["n"], p["success"], *lo_hi(p["success_ci"]),
                 p["mean_success"], p["std_success"], " ".join(map(str, p["run_ids"])), code(p["run_ids"])] for p in d.get("points", [])]
    elif name == "q_desired":
        header = ["step", "arm", "joint", "q_desired_rad", "reference_q_desired_rad", "disturbance_active", "run_id", "code"]
        window = d.get("window") or [0, 0]
        ref = {(a["arm"], j): values for a in d.get("reference", []) for j, values in enumerate(a["joints"])}
        rows = [[step, a["arm"], j, v, (ref.get((a["arm"], j)) or [])[k] if k < len(ref.get((a["arm"], j)) or []) else None,
                 window[0] < step <= window[1], d["run_id"], code([d["run_id"]])]
                for a in d.get("arms", []) for j, values in enumerate(a["joints"]) for k, (step, v) in enumerate(zip(d["steps"], values))]
    else:
        header = ["action_space", "runs", "episodes", "success", "success_ci_low", "success_ci_high", "mean_success", "std_success",
                  "run_ids", "code"]
        rows = [[b["action_space"], b["runs"], b["n"], b["success"], *lo_hi(b["success_ci"]), b["mean_success"], b["std_success"],
                 " ".join(map(str, b["run_ids"])), code(b["run_ids"])] for b in d.get("bars", [])]
    return header, rows
