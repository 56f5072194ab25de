"""The report's maths against numbers worked out by hand (durations with a failure counted as the cap, the
offset bins with an open last one, means and standard deviations, Wilson intervals), and verdicts that flip
when their data does: reproduced, refuted only with qualified runs and separated intervals, inconclusive
otherwise."""

from pathlib import Path

import numpy as np
import pytest

from app.services.study_report import (
    EvalInfo, Judged, RunInfo, bin_index, disturbance_panel, duration, judge_runs, learning_panel, panel_rows,
    peg_offset_panel, q_desired_panel, transfer_panel, wilson,
)

SPACES = ("joint_position", "cartesian_impedance", "variable_impedance")
BUDGET = 100_000


def _runs(clearances=(2.0,), seeds=(0, 1), status="succeeded", cap=100):
    out, i = [], 1
    for s in SPACES:
        for c in clearances:
            for seed in seeds:
                out.append(RunInfo(id=i, action_space=s, clearance_mm=c, seed=seed, status=status, max_episode_steps=cap,
                                   code="git:abc", eval_episodes=10))
                i += 1
    return out


def _evals(runs, panel):
    return [EvalInfo(id=100 + r.id, run_id=r.id, panel=panel, status="succeeded") for r in runs]


def _ep(setting=0.0, success=False, first=None, offset=None, physical=None, reference=None):
    return {"setting": setting, "episode": 0, "success": success, "physical_success": success if physical is None else physical,
            "first_success_step": first, "ee_offset_mm": offset, "disturbance_n": 1.0, "reference_success": reference}


def _trained(runs, converged=True, steps=BUDGET):
    return {r.id: Judged(converged=converged, trained_env_steps=steps, untrained=not converged) for r in runs}


def _series(last_k, steps=(40_000, 80_000, 120_000)):
    """A run's evaluation curve ending in the rates ``last_k`` at ``steps``."""
    y = np.asarray(last_k, dtype=float)
    return {"env_steps": (np.asarray(steps[-len(y):], dtype=float), y), "epoch": (np.arange(1, len(y) + 1) * 10.0, y)}


def test_duration_bins_and_wilson():
    assert duration({"first_success_step": 37, "success": True}, 400) == 37
    assert duration({"first_success_step": None, "success": False}, 400) == 400  # a failure counts as the step limit
    assert duration({"first_success_step": 37, "success": True, "physical_success": False}, 400) == 400  # not physical
    edges = [0.0, 10.0, 20.0, 40.0]
    # an open last bin: 40 and 500 mm are past the last edge, not in the 20-40 bin
    assert [bin_index(v, edges) for v in (0.0, 9.99, 10.0, 39.0, 40.0, 500.0, -1.0)] == [0, 0, 1, 2, 3, 3, 0]
    assert wilson(9, 10) == pytest.approx([0.5958, 0.9821], abs=1e-4)  # the "0.60-0.98"
    assert wilson(0, 10)[0] == 0.0 and wilson(0, 0) is None


def test_learning_all_three_converge_at_2mm_is_reproduced():
    runs = _runs()
    series = {r.id: _series([0.9, 1.0, 0.9]) for r in runs}
    p = learning_panel(runs, series, converged=0.9, converge_k=3, budget_env_steps=BUDGET)
    claim = p["claims"][0]
    assert claim["verdict"] == "reproduced" and "JP: 2 of 2 runs converged" in claim["why"]
    g = p["data"]["groups"][0]
    assert g["final"]["converged_runs"] == 2 and g["final"]["last_k_episodes"] == 60
    assert g["final"]["last_k_ci"] == wilson(56, 60) and g["runs"][0]["last_ci"] == wilson(9, 10)
    assert g["final"]["iqm"] == pytest.approx(0.9) and g["final"]["iqm_ci"] == [0.9, 0.9]  # both seeds end at 0.9
    # a single evaluation above the threshold after two below is not convergence
    series = {r.id: _series([0.0, 0.2, 1.0]) for r in runs}
    p = learning_panel(runs, series, converged=0.9, converge_k=3, budget_env_steps=BUDGET)
    assert p["data"]["groups"][0]["final"]["converged_runs"] == 0 and p["claims"][0]["verdict"] != "reproduced"


def test_a_report_restricted_to_2mm_does_not_judge_the_claim_at_0_5mm():
    runs = _runs()
    series = {r.id: _series([1.0, 1.0, 1.0] if r.action_space == "joint_position" else [0.1, 0.0, 0.2]) for r in runs}
    whole = learning_panel(runs, series, converged=0.9, converge_k=3, budget_env_steps=BUDGET)
    assert whole["claims"][1]["why"] == "the study has no JP, CI, VCI runs at 0.5 mm"
    p = learning_panel(runs, series, converged=0.9, converge_k=3, budget_env_steps=BUDGET, scope=(2.0,))
    assert [c["verdict"] for c in p["claims"]] == ["refuted", "inconclusive"]
    assert p["claims"][1]["why"] == "not judged: this report holds the runs at 2 mm only" and p["claims"][1]["judged"] is False
    assert p["verdict"] == "refuted"  # the panel's verdict is its judged claim's (the whole study's: refuted too, by claim 1)
    all_converge = {r.id: _series([1.0, 1.0, 1.0]) for r in runs}
    p = learning_panel(runs, all_converge, converged=0.9, converge_k=3, budget_env_steps=BUDGET, scope=(2.0,))
    assert [c["verdict"] for c in p["claims"]] == ["reproduced", "inconclusive"] and p["verdict"] == "reproduced"
    assert learning_panel(runs, all_converge, converged=0.9, converge_k=3, budget_env_steps=BUDGET)["verdict"] == "inconclusive"


def test_learning_all_zeros_is_inconclusive_not_refuted():
    runs = _runs(clearances=(2.0, 0.5))
    series = {r.id: _series([0.0, 0.0, 0.0], steps=(20_000, 30_000, 40_000)) for r in runs}
    p = learning_panel(runs, series, converged=0.9, converge_k=3, budget_env_steps=4_000_000)
    assert [c["verdict"] for c in p["claims"]] == ["inconclusive", "inconclusive"] and p["verdict"] == "inconclusive"
    why = p["claims"][0]["why"]
    assert "0 of 2 runs converged" in why and "2 of 2 runs neither converged nor trained the claim's 4M env steps (they got at most 40k)" in why


def test_learning_jp_converged_others_trained_to_budget_and_not_is_refuted():
    runs = _runs(clearances=(2.0, 0.5))
    series = {r.id: _series([1.0, 1.0, 1.0] if r.action_space == "joint_position" else [0.1, 0.0, 0.2]) for r in runs}
    p = learning_panel(runs, series, converged=0.9, converge_k=3, budget_env_steps=BUDGET)
    # claim 1 (all converge at 2 mm) refuted; claim 2 (only JP at 0.5 mm) reproduced: the same data
    assert [c["verdict"] for c in p["claims"]] == ["refuted", "reproduced"]
    assert p["claims"][0]["status"] == {"JP": "converged", "CI": "not converged", "VCI": "not converged"}
    # the same numbers from runs cut short of the budget cannot refute it
    p = learning_panel(runs, series, converged=0.9, converge_k=3, budget_env_steps=10 * BUDGET)
    assert [c["verdict"] for c in p["claims"]] == ["inconclusive", "inconclusive"]
    # VCI converges at 0.5 mm too: "only joint position" is refuted by converged runs whatever their budget
    for r in runs:
        if r.action_space == "variable_impedance":
            series[r.id] = _series([0.9, 0.9, 1.0])
    p = learning_panel(runs, series, converged=0.9, converge_k=3, budget_env_steps=10 * BUDGET)
    assert p["claims"][1]["verdict"] == "refuted"


def test_a_cap_shorter_than_the_oracle_needs_is_said():
    runs = _runs(clearances=(2.0, 0.5), cap=200)  # the joint-position oracle needs up to 233 / 341 steps
    series = {r.id: _series([0.0, 0.0, 0.0]) for r in runs}
    p = learning_panel(runs, series, converged=0.9, converge_k=3, budget_env_steps=BUDGET)
    assert "success is capped: joint_position at 2 mm (sim) needs up to 233 steps" in p["claims"][0]["why"]
    assert "joint_position at 0.5 mm (sim) needs up to 341" in p["claims"][1]["why"] and len(p["data"]["capped"]) == 2
    runs = _runs(clearances=(2.0,), cap=400)
    assert learning_panel(runs, {r.id: _series([0.0, 0.0, 0.0]) for r in runs}, converged=0.9)["data"]["capped"] == []


def test_learning_interval_reaching_the_threshold_is_inconclusive():
    runs = _runs()
    # CI and VCI: 8, 9, 9 of 10, trained to budget; no run converged, but the pooled 52/60 has an interval reaching 0.9
    series = {r.id: _series([1.0, 1.0, 1.0] if r.action_space == "joint_position" else [0.8, 0.9, 0.9]) for r in runs}
    p = learning_panel(runs, series, converged=0.9, converge_k=3, budget_env_steps=BUDGET)
    assert wilson(52, 60)[1] >= 0.9
    assert p["claims"][0]["verdict"] == "inconclusive" and "its interval reaches 0.9" in p["claims"][0]["why"]
    header, rows = panel_rows(p, {r.id: r.code for r in runs})
    assert header[:4] == ["action_space", "clearance_mm", "x_axis", "x"] and rows[0][-1] == "git:abc"


def test_judge_runs_counts_convergence_steps_and_untrained():
    runs = _runs(seeds=(0,))
    series = {1: _series([0.9, 0.9, 0.9]), 2: _series([0.0, 0.0, 0.0]), 3: {"env_steps": (np.zeros(0), np.zeros(0))}}
    j = judge_runs(runs, series, converged=0.9, converge_k=3)
    assert j[1] == Judged(True, 120_000, False) and j[2] == Judged(False, 120_000, True) and j[3] == Judged(False, 0, True)


def _disturbance_data(runs, jp_first=10, other_first=60, jp_recover=True):
    episodes = {}
    for r in runs:
        first = jp_first if r.action_space == "joint_position" else other_first
        ok = jp_recover or r.action_space != "joint_position"
        episodes[100 + r.id] = [_ep(success=ok, first=first if ok else None, offset=5.0 + i, reference=True) for i in range(10)]
    return episodes


def test_disturbance_recovery_and_speed_flip_with_the_data():
    runs = _runs()
    evals = _evals(runs, "disturbance")
    p = disturbance_panel(runs, evals, _disturbance_data(runs), edges=[0.0, 10.0, 20.0], recovered=0.5,
                          judged=_trained(runs), budget_env_steps=BUDGET)
    assert [c["verdict"] for c in p["claims"]] == ["reproduced", "reproduced"]
    jp = next(g for g in p["data"]["groups"] if g["action_space"] == "joint_position")
    assert jp["recovered"] == 1.0 and jp["recovered_ci"] == wilson(20, 20) and jp["mean_duration_ci"] == [10.0, 10.0]
    assert [b["episodes"] for b in jp["bins"]] == [10, 10, 0] and jp["bins"][-1]["hi_mm"] is None  # 5-14 mm: two bins
    # the same data from runs that did not converge shows nothing about trained policies
    p = disturbance_panel(runs, evals, _disturbance_data(runs), edges=[0.0, 10.0, 20.0], recovered=0.5,
                          judged=_trained(runs, converged=False), budget_env_steps=BUDGET)
    assert [c["verdict"] for c in p["claims"]] == ["inconclusive", "inconclusive"]
    assert "judged on converged runs only: 0 of 6" in p["claims"][0]["why"]
    # one unconverged JP run that never recovers is left out; the converged one decides
    data = _disturbance_data(runs)
    data[101] = [_ep(offset=5.0, reference=True) for _ in range(10)]
    judged = {**_trained(runs), 1: Judged(converged=False, trained_env_steps=BUDGET, untrained=True)}
    p = disturbance_panel(runs, evals, data, edges=[0.0, 10.0, 20.0], recovered=0.5, judged=judged, budget_env_steps=BUDGET)
    assert p["claims"][0]["verdict"] == "reproduced" and p["data"]["judged_on_runs"] == [2, 3, 4, 5, 6]
    assert "5 of 6 (1 never inserted in training" in p["claims"][0]["why"]
    jp = next(g for g in p["data"]["groups"] if g["action_space"] == "joint_position")
    assert jp["recovered"] == 0.5  # the data shows every run
    # JP slower than the others: refuted
    p = disturbance_panel(runs, evals, _disturbance_data(runs, jp_first=90), edges=[0.0, 10.0, 20.0], recovered=0.5,
                          judged=_trained(runs), budget_env_steps=BUDGET)
    assert p["claims"][1]["verdict"] == "refuted"
    # JP never inserts after a push although its references did: recovery refuted
    p = disturbance_panel(runs, evals, _disturbance_data(runs, jp_recover=False), edges=[0.0, 10.0, 20.0], recovered=0.5,
                          judged=_trained(runs), budget_env_steps=BUDGET)
    assert p["claims"][0]["verdict"] == "refuted" and "JP 2 mm recovered 0/20" in p["claims"][0]["why"]
    # ... the same from untrained runs cut short: inconclusive
    p = disturbance_panel(runs, evals, _disturbance_data(runs, jp_recover=False), edges=[0.0, 10.0, 20.0], recovered=0.5,
                          judged=_trained(runs, converged=False, steps=1000), budget_env_steps=BUDGET)
    assert p["claims"][0]["verdict"] == "inconclusive"


def test_disturbance_without_inserted_references_is_inconclusive():
    runs = _runs()
    episodes = {100 + r.id: [_ep(offset=5.0, reference=False) for _ in range(4)] for r in runs}
    p = disturbance_panel(runs, _evals(runs, "disturbance"), episodes, edges=[0.0, 10.0], recovered=0.5,
                          judged=_trained(runs), budget_env_steps=BUDGET)
    assert [c["verdict"] for c in p["claims"]] == ["inconclusive", "inconclusive"]
    assert "nothing to recover to" in p["claims"][0]["why"] and "step cap" in p["claims"][1]["why"]
    # rows stored before the reference was: recovery cannot be judged, whatever they show
    old = {k: [{**e, "reference_success": None} for e in v] for k, v in _disturbance_data(runs, jp_recover=False).items()}
    p = disturbance_panel(runs, _evals(runs, "disturbance"), old, edges=[0.0, 10.0], recovered=0.5, judged=_trained(runs))
    assert p["claims"][0]["verdict"] == "inconclusive" and "no reference stored" in p["claims"][0]["why"]
    runs[0] = RunInfo(**{**runs[0].__dict__, "status": "running"})
    p = disturbance_panel(runs, _evals(runs, "disturbance"), episodes, edges=[0.0, 10.0], recovered=0.5)
    assert p["verdict"] == "pending" and any("run 1" in m and "running" in m for m in p["missing"])


def _peg_data(runs, rate_at):
    """50 episodes per setting; ``rate_at(space, clearance, offset)`` of them succeed."""
    out = {}
    for r in runs:
        rows = []
        for off in (2.5, 10.0):
            k = int(round(50 * rate_at(r.action_space, r.clearance_mm, off)))
            rows += [_ep(off, success=i < k) for i in range(50)]
        out[100 + r.id] = rows
    return out


def test_peg_offset_verdicts_flip_with_the_data():
    runs = _runs(clearances=(2.0, 0.5))
    evals = _evals(runs, "peg_offset")
    base = {"joint_position": 1.0, "cartesian_impedance": 0.7, "variable_impedance": 0.4}

    def falling(s, c, off):  # falls with the offset and at the smaller clearance
        return base[s] * (1.0 if off < 5 else 0.2) * (1.0 if c == 2.0 else 0.5)

    p = peg_offset_panel(runs, evals, _peg_data(runs, falling), judged=_trained(runs), budget_env_steps=BUDGET)
    assert [c["verdict"] for c in p["claims"]] == ["reproduced", "reproduced"]
    jp = next(x for x in p["data"]["points"] if x["action_space"] == "joint_position" and x["clearance_mm"] == 2.0 and x["offset_mm"] == 2.5)
    assert jp["success"] == 1.0 and jp["n"] == 100 and jp["success_ci"] == wilson(100, 100) and jp["runs"] == 2
    assert p["claims"][1]["probability_of_improvement"]["JP>CI"]["poi"] == 1.0
    # the same runs at 2 mm only: the offsets' part holds, the clearance's part cannot be judged
    runs_2mm = [r for r in runs if r.clearance_mm == 2.0]
    p2 = peg_offset_panel(runs_2mm, _evals(runs_2mm, "peg_offset"), _peg_data(runs_2mm, falling), judged=_trained(runs_2mm),
                          budget_env_steps=BUDGET)
    assert [c["verdict"] for c in p2["claims"]] == ["inconclusive", "reproduced"]
    assert "the clearance's part needs converged runs at two clearances (here 2 mm only)" in p2["claims"][0]["why"]
    # everything zero: nothing decreases, nothing ranks: inconclusive, never refuted
    p = peg_offset_panel(runs, evals, _peg_data(runs, lambda s, c, o: 0.0), judged=_trained(runs, False, 1000), budget_env_steps=BUDGET)
    assert [c["verdict"] for c in p["claims"]] == ["inconclusive", "inconclusive"]
    # VCI best and rising with the offset, from trained runs: refuted
    rising = {"joint_position": 0.1, "cartesian_impedance": 0.1, "variable_impedance": 0.2}
    p = peg_offset_panel(runs, evals, _peg_data(runs, lambda s, c, o: rising[s] * (1 if o < 5 else 4.5)), judged=_trained(runs),
                         budget_env_steps=BUDGET)
    assert [c["verdict"] for c in p["claims"]] == ["refuted", "refuted"]
    header, rows = panel_rows(p, {r.id: r.code for r in runs})
    assert "success_ci_low" in header and len(rows) == 3 * 2 * 2


def test_transfer_verdicts_flip_with_the_data_and_say_proxy():
    runs = _runs()
    evals = _evals(runs, "transfer")
    best = {"joint_position": 0.0, "cartesian_impedance": 1.0, "variable_impedance": 0.5}
    episodes = {100 + r.id: [_ep(success=i < 20 * best[r.action_space]) for i in range(20)] for r in runs}
    p = transfer_panel(runs, evals, episodes, judged=_trained(runs), budget_env_steps=BUDGET)
    assert [b["success"] for b in p["data"]["bars"]] == [0.0, 1.0, 0.5] and p["data"]["bars"][0]["success_ci"] == wilson(0, 40)
    assert [c["verdict"] for c in p["claims"]] == ["reproduced", "reproduced"] and "simulation proxy" in p["claims"][0]["claim"]
    assert "real Franka" in p["note"] and "proxy" in p["title"]
    for r in runs:  # JP best, CI half: both claims refuted
        if r.action_space != "variable_impedance":
            episodes[100 + r.id] = [_ep(success=r.action_space == "joint_position" or i < 10) for i in range(20)]
    p = transfer_panel(runs, evals, episodes, judged=_trained(runs), budget_env_steps=BUDGET)
    assert [c["verdict"] for c in p["claims"]] == ["refuted", "refuted"]
    # ... but not from runs cut short of the budget
    p = transfer_panel(runs, evals, episodes, judged=_trained(runs, False, 1000), budget_env_steps=BUDGET)
    assert [c["verdict"] for c in p["claims"]] == ["inconclusive", "inconclusive"] and "untrained" in p["claims"][0]["why"]
    # close rates: the intervals overlap
    episodes = {100 + r.id: [_ep(success=i < (11 if r.action_space == "cartesian_impedance" else 10)) for i in range(20)] for r in runs}
    p = transfer_panel(runs, evals, episodes, judged=_trained(runs), budget_env_steps=BUDGET)
    assert [c["verdict"] for c in p["claims"]] == ["inconclusive", "inconclusive"]
    # a physical failure counts as a failure even where the peg went in
    episodes[101] = [_ep(success=True, physical=False)] * 20
    assert transfer_panel(runs, evals, episodes)["data"]["bars"][0]["run_rates"][0] == 0.0


def _recording(q, ref, force=30.0):
    active = np.zeros(len(q), dtype=bool)
    active[10:40] = True
    return {"run_id": 1, "evaluation_id": 2, "episode_id": 3, "disturbance_n": force, "q_desired": q,
            "disturbance_active": active, "reference_q_desired": ref}


def test_q_desired_reacts_only_when_it_departs_from_the_reference():
    t = np.arange(50)
    ref = np.zeros((50, 2, 7))
    ref[:, 0, 1] = 0.01 * t  # the undisturbed policy moves 0.01 rad per step
    runs = _runs(seeds=(0,))
    judged = _trained(runs)
    # identical to its reference: no reaction, refuted for a trained run, never reproduced
    p = q_desired_panel(runs, _recording(ref.copy(), ref), [], judged=judged, budget_env_steps=BUDGET)
    assert p["verdict"] == "refuted" and p["data"]["reaction"]["departure_rad"] == 0.0
    p = q_desired_panel(runs, _recording(ref.copy(), ref), [], judged=_trained(runs, False, 1000), budget_env_steps=BUDGET)
    assert p["verdict"] == "inconclusive"
    # moving as fast as the reference does, but not away from it: still no reaction
    assert q_desired_panel(runs, _recording(ref + 0.005, ref), [], judged=judged, budget_env_steps=BUDGET)["verdict"] == "refuted"
    # 3 steps after the push starts it departs by 0.05 rad > 0.01: reproduced (by a converged run only)
    q = ref.copy()
    q[13:, 0, 3] += 0.05
    p = q_desired_panel(runs, _recording(q, ref), [], judged=judged, budget_env_steps=BUDGET)
    assert p["verdict"] == "reproduced" and p["data"]["window"] == [10, 40]
    assert q_desired_panel(runs, _recording(q, ref), [], judged=_trained(runs, False, BUDGET))["verdict"] == "inconclusive"
    header, rows = panel_rows(p, {1: "git:abc"})
    flagged = [r for r in rows if r[1] == 0 and r[2] == 0]
    assert [r[0] for r in flagged if r[5]] == list(range(11, 41))  # steps 11-40 are the recorded frames 10-39
    assert header[4] == "reference_q_desired_rad" and rows[1][4] == 0.0
    # no reference stored (recorded before it was): inconclusive; nothing recorded yet: pending
    assert q_desired_panel(runs, _recording(q, None), [], judged=judged)["verdict"] == "inconclusive"
    assert q_desired_panel([], None, ["run 1 is running"])["verdict"] == "pending"


def test_the_stored_study_recomputed_from_its_data_refutes_nothing():
    """docs/results/session6: the 40k-step paper-reduced study in which no run inserted once, whose report (the
    code of then) marked all nine comparisons refuted."""
    import json

    module = _report_study_script()
    stored = json.loads((ROOT / "docs" / "results" / "session6" / "report.json").read_text())
    assert sum(c["verdict"] == "refuted" for p in stored["panels"].values() for c in p["claims"]) == 8  # as stored
    panels = module.recompute(stored)
    verdicts = {name: [c["verdict"] for c in p["claims"]] for name, p in panels.items()}
    assert all(v == "inconclusive" for vs in verdicts.values() for v in vs), verdicts


def test_the_learning_figure_counts_only_the_seeds_its_curve_holds():
    module = _report_study_script()
    both = {"run_ids": [1, 2], "runs": [{"last": 0.9}, {"last": 0.5}]}
    one = {"run_ids": [17, 18], "runs": [{"last": 0.93}, {"last": None}]}  # run 18 still queued
    assert module.seeds_label(both) == "2 seeds" and module.seeds_label(one) == "1 of 2 seeds"


ROOT = Path(__file__).resolve().parents[2]


def _report_study_script():
    """scripts/report_study.py, loaded as a module (scripts/ is not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("report_study", ROOT / "scripts" / "report_study.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
